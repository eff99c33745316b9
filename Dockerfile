# crossmon: one image for the API, the workers and the one-shot migration (docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    CROSSMON_DATA_DIR=/data

WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY worker ./worker
COPY migrations ./migrations
COPY static ./static
# Editable install: the migrations are found next to the package (app/db/session.py).
RUN pip install -e . \
    && useradd --system --uid 10001 --home-dir /data crossmon \
    && mkdir -p /data/store && chown -R crossmon /data

USER crossmon
VOLUME ["/data"]
EXPOSE 8000
# The API only; workers run as their own containers (docker compose up --scale worker=N).
CMD ["crossmon", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
