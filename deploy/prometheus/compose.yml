# Prometheus scrape config for deploy/compose.yaml: every role serves /metrics on :9100 in
# its container; Docker's DNS gives one A record per replica of a scaled service, so
# `--scale actor=N` needs no edit here.
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: vtt-replay
    dns_sd_configs: [{ names: ["replay"], type: A, port: 9100, refresh_interval: 15s }]
  - job_name: vtt-learner
    dns_sd_configs: [{ names: ["learner"], type: A, port: 9100, refresh_interval: 15s }]
  - job_name: vtt-actor
    dns_sd_configs: [{ names: ["actor"], type: A, port: 9100, refresh_interval: 15s }]
