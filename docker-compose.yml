# A deployment: PostgreSQL, a one-shot migration, and the stateless app (scale it with
# `docker compose up --scale app=3` behind a TLS-terminating proxy; each container also runs
# several uvicorn workers). Clips rendered by `tdbm render` are mounted read-only at /clips.
#
#   export TDBM_ADMIN_TOKEN=$(python -c 'import secrets; print(secrets.token_urlsafe(32))')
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
      TDBM_ADMIN_TOKEN: ${TDBM_ADMIN_TOKEN:?set TDBM_ADMIN_TOKEN}
      TDBM_CLIPS_DIR: /clips
      TDBM_CLIPS_PER_PARTICIPANT: ${TDBM_CLIPS_PER_PARTICIPANT:-10}
      TDBM_ATTENTION_CHECKS: ${TDBM_ATTENTION_CHECKS:-1}
      TDBM_COMPLETION_URL: ${TDBM_COMPLETION_URL:-}
      # The proxy in front terminates TLS; trust its X-Forwarded-* so cookies are Secure.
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
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
