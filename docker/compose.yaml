# docker compose -f docker/compose.yaml up --build
# PostgreSQL, one API server (no workers of its own) and two worker processes, with API keys.
# They share the database and the payload volume; scale the workers with
# `docker compose -f docker/compose.yaml up --scale worker=N`. A key:
#   docker compose -f docker/compose.yaml exec api bopah keys create --tenant my-team
# Not run on the machine this was written on (no container engine that can run containers);
# see docs/scale-out.md.
x-bopah: &bopah
  build:
    context: ..
    dockerfile: docker/Dockerfile
  volumes:
    - payloads:/data
  environment: &env
    BOPAH_DATABASE_URL: postgres://bopah:bopah@db/bopah
    BOPAH_PAYLOAD_DIR: /data
    BOPAH_AUTH: keys
    BOPAH_LOG: info
  depends_on:
    db:
      condition: service_healthy

services:
  db:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: bopah
      POSTGRES_PASSWORD: bopah
      POSTGRES_DB: bopah
    volumes:
      - db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "bopah", "-d", "bopah"]
      interval: 2s
      retries: 30
  api:
    <<: *bopah
    command: ["serve", "--workers", "0"]
    ports:
      - "8080:8080"
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /healthz HTTP/1.0\\r\\n\\r\\n' >&3 && grep -q ok <&3"]
      interval: 10s
  worker:
    <<: *bopah
    command: ["worker"]
    deploy:
      replicas: 2
volumes:
  db:
  payloads:
