# A deployment: Caddy (TLS, timeouts, body caps) in front of the stateless app, PostgreSQL,
# and a one-shot migration. Only Caddy is reachable from outside; scale the app with
# `docker compose up --scale app=3` (Caddy finds every container by its DNS name). Each app
# container runs 2 uvicorn workers, each with TDBM_MAX_CONCURRENT_REQUESTS database
# connections: keep containers × workers × that below PostgreSQL's max_connections (100).
# Clips rendered by `tdbm render` are mounted read-only at /clips. docs/survey.md,
# "Deployment", explains every setting.
#
#   export TDBM_ADMIN_TOKEN=$(python -c 'import secrets; print(secrets.token_urlsafe(32))')
#   export TDBM_SITE_ADDRESS=study.example.org     # or localhost for a local try
#   docker compose up -d
#   docker compose run --rm app tdbm simulate-raters --url http://app:8000 --participants 5
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: tdbm
      POSTGRES_PASSWORD: tdbm
      POSTGRES_DB: tdbm
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U tdbm -d tdbm"]
      interval: 2s
      timeout: 3s
      retries: 30

  migrate:
    build: .
    command: ["tdbm", "db", "upgrade"]
    environment: &env
      TDBM_DATABASE_URL: postgresql+psycopg://tdbm:tdbm@db:5432/tdbm
      TDBM_ADMIN_TOKEN: ${TDBM_ADMIN_TOKEN:?set TDBM_ADMIN_TOKEN (at least 32 characters)}
      TDBM_CLIPS_DIR: /clips
      TDBM_CLIPS_PER_PARTICIPANT: ${TDBM_CLIPS_PER_PARTICIPANT:-10}
      TDBM_ATTENTION_CHECKS: ${TDBM_ATTENTION_CHECKS:-1}
      TDBM_COMPLETION_URL: ${TDBM_COMPLETION_URL:-}
      TDBM_MAX_CONCURRENT_REQUESTS: ${TDBM_MAX_CONCURRENT_REQUESTS:-16}
      # Caddy terminates TLS; the app trusts its X-Forwarded-* (so the scheme is https, the
      # cookies Secure and the client address the participant's). Only Caddy can reach it.
      FORWARDED_ALLOW_IPS: "*"
    depends_on:
      db:
        condition: service_healthy

  app:
    build: .
    command: ["tdbm", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    environment: *env
    volumes:
      - ${TDBM_CLIPS_HOST_DIR:-./demo_out/clips}:/clips:ro
    expose:
      - "8000"
    depends_on:
      migrate:
        condition: service_completed_successfully

  proxy:
    image: caddy:2
    command: ["caddy", "run", "--adapter", "caddyfile", "--config", "/etc/caddy/Caddyfile"]
    environment:
      TDBM_SITE_ADDRESS: ${TDBM_SITE_ADDRESS:-localhost}
    volumes:
      - ./deploy/Caddyfile:/etc/caddy/Caddyfile:ro
      - caddy_data:/data
    ports:
      - "80:80"
      - "443:443"
    depends_on:
      - app

volumes:
  pgdata:
  caddy_data:
