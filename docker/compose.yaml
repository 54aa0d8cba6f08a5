# semslam with a Zenoh router (docker compose -f docker/compose.yaml up -d).
#
#   robots ──tcp/7447──> zenoh (router) <──client── semslam ──> SQLite in the semslam-data volume
#                                                   └─ HTTP API + web viewer on :8080
#
# PostgreSQL instead of SQLite (a second daemon, semslam-postgres, on :8081):
#   docker compose -f docker/compose.yaml --profile postgres up -d zenoh postgres semslam-postgres
# N daemons on one PostgreSQL map (each robot mapped by one of them, handed over when one dies; HTTP on 8081-...):
#   docker compose -f docker/compose.yaml --profile postgres up -d --scale semslam-postgres=3 zenoh postgres semslam-postgres
# Robots (or `semslam replay`) connect to tcp/<host>:7447. Health: `docker compose ps` (semslam/v1/stats query);
# the router's REST plugin also answers it: curl http://localhost:8000/semslam/v1/stats

name: semslam

x-semslam: &semslam
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: semslam:latest
  restart: unless-stopped
  init: true
  stop_grace_period: 15s
  depends_on:
    zenoh:
      condition: service_started
  healthcheck:
    test: ["CMD", "python", "/app/healthcheck.py", "--timeout", "5"]
    interval: 30s
    timeout: 10s
    start_period: 30s
    retries: 3

x-semslam-env: &semslam-env
  SEMSLAM_ZENOH__MODE: client
  SEMSLAM_ZENOH__CONNECT: '["tcp/zenoh:7447"]'
  SEMSLAM_ZENOH__LISTEN: "[]"
  SEMSLAM_HTTP__HOST: 0.0.0.0
  SEMSLAM_HTTP__PORT: "8080"

services:
  zenoh:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    restart: unless-stopped
    init: true
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    ports:
      - "7447:7447"
      - "8000:8000"
    environment:
      RUST_LOG: info

  semslam:
    <<: *semslam
    environment:
      <<: *semslam-env
      SEMSLAM_DAEMON__DAEMON_ID: semslam-sqlite
      SEMSLAM_STORAGE__DATABASE_URL: sqlite:////data/semslam.db
    ports:
      - "8080:8080"
    volumes:
      - semslam-data:/data

  postgres:
    image: postgres:16-alpine
    profiles: ["postgres"]
    restart: unless-stopped
    environment:
      POSTGRES_USER: semslam
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-semslam}
      POSTGRES_DB: semslam
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U semslam -d semslam"]
      interval: 5s
      timeout: 5s
      retries: 10

  semslam-postgres:
    <<: *semslam
    profiles: ["postgres"]
    depends_on:
      zenoh:
        condition: service_started
      postgres:
        condition: service_healthy
    environment:
      <<: *semslam-env
      # replicas (--scale): {host} is the container's host name (its id), so every replica has its own daemon id,
      # and its health check finds it; the replicas share the robots by rendezvous hashing over their
      # semslam/v1/alive tokens (peers: only them, not the SQLite daemon on the same router)
      SEMSLAM_DAEMON__DAEMON_ID: semslam-postgres-{host}
      SEMSLAM_DAEMON__ASSIGNMENT: rendezvous
      SEMSLAM_DAEMON__PEERS: semslam-postgres-*
      SEMSLAM_STORAGE__DATABASE_URL: postgresql+psycopg://semslam:${POSTGRES_PASSWORD:-semslam}@postgres:5432/semslam
    ports:
      - "8081-8088:8080"  # one host port per replica, up to 8

volumes:
  semslam-data:
  postgres-data:
