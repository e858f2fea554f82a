# Prometheus scrape config for `vtt local` (one process, one /metrics endpoint).
#   vtt local --metrics-port 9100
#   prometheus --config.file=deploy/prometheus/local.yml
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: vtt-local
    static_configs:
      - targets: ["127.0.0.1:9100"]
        labels: { layout: local }
