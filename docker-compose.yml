# PlugWatch with PostgreSQL.
#   PLUGWATCH_SECRET_KEY=$(python3 -c 'import secrets; print(secrets.token_hex(32))') \
#     docker compose up -d
# PLUGWATCH_SECRET_KEY is required (no default secret ships); POSTGRES_PASSWORD defaults to
# "plugwatch" and should be set for anything beyond a local trial. Migrations are applied on
# every start, before the service listens on port 8000.
#
# The service speaks plain HTTP. For TLS (README "TLS"), run the proxy profile too:
#   PUBLIC_HOST=plugwatch.plant.example PLUGWATCH_SECRET_KEY=... \
#     docker compose --profile tls up -d
# Caddy obtains a certificate for PUBLIC_HOST and forwards to the service; then remove the
# service's "8000:8000" so that only 80/443 are reachable and keys never cross the network in
# clear.
services:
  db:
    image: postgres:15-alpine
    environment:
      POSTGRES_USER: plugwatch
      POSTGRES_PASSWORD: "${POSTGRES_PASSWORD:-plugwatch}"
      POSTGRES_DB: plugwatch
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "plugwatch", "-d", "plugwatch"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  plugwatch:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      PLUGWATCH_DATABASE_URL: "postgresql+psycopg://plugwatch:${POSTGRES_PASSWORD:-plugwatch}@db:5432/plugwatch"
      PLUGWATCH_MODE: production
      PLUGWATCH_SECRET_KEY: "${PLUGWATCH_SECRET_KEY:?set PLUGWATCH_SECRET_KEY}"
      PLUGWATCH_DATA_DIR: /data
    command: ["sh", "-c", "plugwatch db upgrade && plugwatch serve --host 0.0.0.0 --port 8000"]
    ports:
      - "8000:8000"
    volumes:
      - plugwatch-data:/data
    restart: unless-stopped

  proxy:
    image: caddy:2-alpine
    profiles: ["tls"]
    depends_on:
      - plugwatch
    command: ["caddy", "reverse-proxy", "--from", "${PUBLIC_HOST:?set PUBLIC_HOST}",
              "--to", "plugwatch:8000"]
    ports:
      - "80:80"
      - "443:443"
    volumes:
      - caddy-data:/data

  # Optional monitoring (docs/integrations.md): `docker compose --profile monitoring up -d`, after
  # writing a read-scope key to deploy/prometheus/secrets/plugwatch-read.key. Grafana on :3000
  # (admin / GRAFANA_ADMIN_PASSWORD) has the PlugWatch dashboard provisioned.
  prometheus:
    image: prom/prometheus:v2.53.0
    profiles: ["monitoring"]
    depends_on:
      - plugwatch
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./deploy/prometheus/secrets:/etc/prometheus/secrets:ro
      - prometheus-data:/prometheus
    ports:
      - "9090:9090"
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.1.0
    profiles: ["monitoring"]
    depends_on:
      - prometheus
    environment:
      GF_SECURITY_ADMIN_PASSWORD: "${GRAFANA_ADMIN_PASSWORD:-plugwatch}"
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "3000:3000"
    restart: unless-stopped

volumes:
  pgdata: {}
  plugwatch-data: {}
  caddy-data: {}
  prometheus-data: {}
  grafana-data: {}
