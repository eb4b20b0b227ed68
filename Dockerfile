# The TDBM app (survey, dashboard, REST API, planner endpoint) for docker-compose.yml.
# Build: docker build -t tdbm .     Run: see docker-compose.yml (PostgreSQL + migrate + app).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
# ffmpeg libraries come with the PyAV wheel; nothing else native is needed to serve.
WORKDIR /srv/tdbm
COPY pyproject.toml README.md alembic.ini ./
COPY requirements ./requirements
COPY analysis ./analysis
COPY renderer ./renderer
COPY app ./app
COPY migrations ./migrations
COPY static ./static
# the releases CI tested (docs/install.md)
RUN pip install -c requirements/lock.txt . && useradd --system --home /srv/tdbm tdbm
USER tdbm

EXPOSE 8000
# Migrations are a separate one-shot service in docker-compose.yml; this only serves.
CMD ["tdbm", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
