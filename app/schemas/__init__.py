"""Every request and response body of the app (pydantic models), apart from the ORM tables.

- :mod:`app.schemas.survey`: the participant API (participants, clips, responses, events)
- :mod:`app.schemas.planner`: planner scenes and batches, with their size limits
- :mod:`app.schemas.fits`: the body of a refit
- :mod:`app.schemas.clips`: the renderer's clip manifest as the import reads it

Nothing is imported here: a module loads only what its own bodies need (the fits schema
loads the mapping package, which the participant routes never need).
"""
