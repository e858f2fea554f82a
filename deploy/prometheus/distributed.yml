# Prometheus scrape config for the multi-process layout: one replay, one learner, N actors,
# each started with its own --metrics-port (the defaults below; adjust hosts for multi-host).
#   vtt replay  --metrics-port 9101
#   vtt learner --metrics-port 9102
#   vtt actor   --metrics-port 9110 (9111, 9112, ... for further actors)
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: vtt-replay
    static_configs:
      - targets: ["127.0.0.1:9101"]
  - job_name: vtt-learner
    static_configs:
      - targets: ["127.0.0.1:9102"]
  - job_name: vtt-actor
    static_configs:
      - targets: ["127.0.0.1:9110", "127.0.0.1:9111", "127.0.0.1:9112", "127.0.0.1:9113"]
