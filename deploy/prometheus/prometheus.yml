# Prometheus scraping PlugWatch. /metrics needs an API key with the read scope:
#   docker compose exec plugwatch plugwatch keys create --scope read --name prometheus \
#     > deploy/prometheus/secrets/plugwatch-read.key
# (deploy/prometheus/secrets/ is git-ignored). With several `plugwatch serve` workers behind one
# address, run them with PROMETHEUS_MULTIPROC_DIR on a shared directory (docs/integrations.md).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: plugwatch
    metrics_path: /metrics
    scheme: http
    authorization:
      type: Bearer
      credentials_file: /etc/prometheus/secrets/plugwatch-read.key
    static_configs:
      - targets: ["plugwatch:8000"]
        labels:
          plant: demo
