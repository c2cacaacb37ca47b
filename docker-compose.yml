# Production-like deployment: PostgreSQL + Redis + the HTTP server + a scalable worker service
# + ONE beat service (the periodic sweep: expired attempt leases, lost broker messages, the reaper).
#   docker compose up -d --scale worker=4        (never scale `beat`; a second one would be harmless, but useless)
# Datasets (the hidden test sets) live in the `datasets` volume, mounted read-only at /datasets;
# register one with:
#   docker compose run --rm server suctionboard admin add-benchmark --name NAME --root /datasets/NAME
# Every variable below maps to a field of server/settings.py (prefix SUCTIONBOARD_).
x-suctionboard-env: &sb-env
  SUCTIONBOARD_DATABASE_URL: postgresql+psycopg2://suctionboard:suctionboard@postgres:5432/suctionboard
  SUCTIONBOARD_BROKER_URL: redis://redis:6379/0
  # the server runs 2 workers: rate limits (log-in, sign-up, tokens, pins) shared in Redis
  SUCTIONBOARD_RATE_LIMIT_STORAGE_URL: redis://redis:6379/1
  SUCTIONBOARD_DATA_DIR: /data
  SUCTIONBOARD_STORAGE_DIR: /data/archives
  # a deployment is served over https (a TLS-terminating proxy in front): cookies always Secure
  SUCTIONBOARD_COOKIE_SECURE: "true"
  # the proxy's address or network, so per-address limits see the real clients (X-Forwarded-For);
  # empty: forwarded headers are ignored and every client counts as the proxy's address
  SUCTIONBOARD_TRUSTED_PROXIES: ""

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: suctionboard
      POSTGRES_PASSWORD: suctionboard
      POSTGRES_DB: suctionboard
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U suctionboard"]
      interval: 5s
      retries: 20

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 20

  server:
    build: .
    environment: *sb-env
    # migrations run on start (`serve` applies them unless --no-upgrade)
    command: ["suctionboard", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    ports:
      - "8000:8000"
    volumes:
      - archives:/data
      - datasets:/datasets:ro
    depends_on:
      postgres: { condition: service_healthy }
      redis: { condition: service_healthy }

  worker:
    build: .
    environment: *sb-env
    command: ["suctionboard", "worker", "--concurrency", "2"]
    restart: unless-stopped
    volumes:
      - archives:/data
      - datasets:/datasets:ro
    depends_on:
      postgres: { condition: service_healthy }
      redis: { condition: service_healthy }
      server: { condition: service_started }

  beat:
    build: .
    environment: *sb-env
    # exactly one per deployment: sends `suctionboard.reap` every SUCTIONBOARD_REAPER_INTERVAL s
    # (default 10); the workers run it. The workers are started WITHOUT --beat.
    command: ["celery", "-A", "worker.app", "beat", "--loglevel", "INFO",
              "--schedule", "/data/celerybeat-schedule"]
    restart: unless-stopped
    volumes:
      - archives:/data
    depends_on:
      redis: { condition: service_healthy }

volumes:
  pgdata:
  redisdata:
  archives:
  datasets:
