# crossmon scale-out: PostgreSQL, a one-shot migration, the API and N workers sharing one store.
#
#   export CROSSMON_ADMIN_TOKEN=$(python -c 'import secrets; print(secrets.token_urlsafe(32))')
#   docker compose up -d --build --scale worker=4
#   docker compose exec api crossmon crossings add HOR-22A --name Hornsby
#   docker compose exec api crossmon keys create --name gw-1 --crossing HOR-22A
#
# See docs/deployment.md (shared volume or S3-compatible store for workers on other machines).

x-crossmon: &crossmon
  build: .
  image: crossmon:latest
  environment:
    CROSSMON_DATABASE_URL: postgresql+psycopg://crossmon:${POSTGRES_PASSWORD:-crossmon}@postgres:5432/crossmon
    CROSSMON_DATA_DIR: /data
    CROSSMON_STORE_DIR: /data/store
    CROSSMON_ADMIN_TOKEN: ${CROSSMON_ADMIN_TOKEN:-}
  volumes:
    - store:/data            # raw passage files: the API writes, every worker reads
  restart: unless-stopped

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: crossmon
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-crossmon}
      POSTGRES_DB: crossmon
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U crossmon -d crossmon"]
      interval: 5s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  migrate:
    <<: *crossmon
    command: ["alembic", "-c", "/app/alembic.ini", "upgrade", "head"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *crossmon
    command: ["crossmon", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5

  worker:
    <<: *crossmon
    # One process per container; scale with `docker compose up --scale worker=N`.
    command: ["crossmon", "worker", "--concurrency", "1"]
    depends_on:
      migrate:
        condition: service_completed_successfully
    stop_grace_period: 90s   # SIGTERM lets the current job finish (lease 60 s)

volumes:
  pgdata:
  store:
