# Scale-out layout: several stateless app replicas and dedicated job workers on one PostgreSQL,
# with the job queue on Redis. `docker compose up --scale app=3` adds replicas; put your own
# proxy (or the one below) in front of them.
#
# Set DEMEANOR_SECRET_KEY to a long random string shared by every replica (it signs researcher
# sessions), and DEMEANOR_ADMIN_EMAIL / DEMEANOR_ADMIN_PASSWORD once to create the first account.
x-demeanor-env: &demeanor-env
  DEMEANOR_DATABASE_URL: postgresql+psycopg://demeanor:demeanor@postgres:5432/demeanor
  DEMEANOR_QUEUE_BACKEND: redis
  DEMEANOR_REDIS_URL: redis://redis:6379/0
  DEMEANOR_EMBEDDED_WORKER: "false"
  DEMEANOR_SECRET_KEY: ${DEMEANOR_SECRET_KEY:?set DEMEANOR_SECRET_KEY}
  DEMEANOR_ADMIN_EMAIL: ${DEMEANOR_ADMIN_EMAIL:-}
  DEMEANOR_ADMIN_PASSWORD: ${DEMEANOR_ADMIN_PASSWORD:-}
  DEMEANOR_HTTPS_ONLY_COOKIES: ${DEMEANOR_HTTPS_ONLY_COOKIES:-true}

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: demeanor
      POSTGRES_PASSWORD: demeanor
      POSTGRES_DB: demeanor
    volumes: ["pgdata:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U demeanor"]
      interval: 2s
      retries: 30

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]

  app:
    build: .
    environment: *demeanor-env
    # Each replica migrates on start (Alembic takes a lock on PostgreSQL, so replicas may race
    # harmlessly); --forwarded-allow-ips trusts the proxy's X-Forwarded-For only.
    command: ["demeanor", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2",
              "--forwarded-allow-ips", "*"]
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_started}
    expose: ["8000"]

  worker:
    build: .
    environment: *demeanor-env
    command: ["python", "-m", "service.jobs.worker", "--workers", "1"]
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_started}

  proxy:
    image: nginx:1.27
    volumes: ["./deploy/nginx.conf:/etc/nginx/conf.d/default.conf:ro"]
    ports: ["8000:80"]
    depends_on: [app]

volumes:
  pgdata:
