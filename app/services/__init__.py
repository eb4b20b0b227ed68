"""Survey-side services: plain functions over a SQLAlchemy session, no HTTP."""
