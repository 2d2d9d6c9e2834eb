# Two HULA service hosts behind nginx, sharing one PostgreSQL database, for Docker or Podman:
#   HULA_API_KEYS=secret docker compose -f deploy/compose.yaml up --build
# No image registry is reachable where this repository is tested: this file is checked for
# YAML syntax only (tests/api/test_deploy.py), never run there.
name: hula
services:
  postgres:
    image: docker.io/library/postgres:15.10-bookworm
    environment:
      POSTGRES_USER: hula
      POSTGRES_PASSWORD: hula
      POSTGRES_DB: hula
    volumes:
      - hula-postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "hula", "-d", "hula"]
      interval: 2s
      retries: 30
  migrate:
    build: ..
    command: ["hula", "db", "upgrade"]
    environment: &hula-env
      HULA_DATABASE_URL: postgresql://hula:hula@postgres:5432/hula
      HULA_API_KEYS: ${HULA_API_KEYS:?set HULA_API_KEYS}
      # Every client has nginx's address here: nginx caps connections per client (limit_conn).
      HULA_MAX_CONNECTIONS_PER_CLIENT: "0"
    depends_on:
      postgres:
        condition: service_healthy
  hula-a:
    build: ..
    environment: *hula-env
    depends_on: &after-migrate
      migrate:
        condition: service_completed_successfully
  hula-b:
    build: ..
    environment: *hula-env
    depends_on: *after-migrate
  nginx:
    image: docker.io/library/nginx:1.27.3-bookworm
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"
    depends_on: [hula-a, hula-b]
volumes:
  hula-postgres:
