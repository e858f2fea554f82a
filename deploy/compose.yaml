# One VTT-SLAC run under Docker Compose: a Zenoh router, the replay (its segment log on a
# volume), the learner (checkpoints on a volume), N actors, Prometheus and Grafana with the
# dashboard provisioned.
#
#   docker compose -f deploy/compose.yaml up -d --build --scale actor=4
#   docker compose -f deploy/compose.yaml up -d --scale actor=8      # more actors, live
#   docker compose -f deploy/compose.yaml logs -f learner
#   docker compose -f deploy/compose.yaml down                       # volumes stay
#
# Grafana: http://localhost:3000 (dashboard "VTT-SLAC actor-learner"), Prometheus:
# http://localhost:9090. Knobs (environment or a .env file beside this one): VTT_RUN,
# VTT_TASK, VTT_IMAGE, VTT_VARIANT (cuda builds the CUDA image; give the learner the GPU with
# VTT_LEARNER_DEVICE=cuda and a `gpus: all` override). The replay's --min-size equals the
# learner's --min-steps, and --samples-per-insert is the learning recipe's 0.5 iterations per
# env step x 128 windows per iteration (services/run_spec.py's LEARN_RECIPE, with its
# --pretrain; tests/deploy/test_deploy_manifests.py derives both from it). The learner signs its weights with the key the
# weights-key service makes on first start (on the weights-key volume, kept across `down`)
# and every actor acts only on weights that verify (docs/OPERATIONS.md, "Who may send
# weights"); a robot actor outside compose needs a copy of it (`docker compose cp`).
name: vtt-slac

x-vtt: &vtt
  image: ${VTT_IMAGE:-vtt-slac:cpu}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
    args:
      VARIANT: ${VTT_VARIANT:-cpu}
  restart: unless-stopped
  stop_grace_period: 60s   # the learner checkpoints on SIGTERM, the actors drain their outbox
  environment:
    OMP_NUM_THREADS: "1"
    PYTHONUNBUFFERED: "1"

x-metrics-health: &metrics-health
  test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9100/metrics', timeout=3)"]
  interval: 10s
  timeout: 5s
  start_period: 120s
  retries: 3

services:
  router:
    <<: *vtt
    command: ["router", "--config", "/app/deploy/zenohd/router.json5"]
    ports: ["7447:7447"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 3)"]
      interval: 5s
      timeout: 5s
      retries: 5

  replay:
    <<: *vtt
    command: ["replay", "--run", "${VTT_RUN:-r1}", "--mode", "client",
              "--connect", "tcp/router:7447", "--task", "${VTT_TASK:-reach}",
              "--data-dir", "/data/replay", "--capacity-steps", "100000",
              "--min-size", "1000", "--samples-per-insert", "64.0",
              "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
    volumes: ["replay-data:/data"]
    depends_on:
      router: { condition: service_healthy }
    healthcheck: *metrics-health

  weights-key:             # once, before the learner and the actors: the run's weights key
    <<: *vtt
    restart: "no"
    command: ["weights-key", "new", "--if-missing", "/keys/weights.key"]
    volumes: ["weights-key:/keys"]

  learner:
    <<: *vtt
    restart: on-failure    # a learner that reached --steps exits 0 and stays down
    command: ["learner", "--run", "${VTT_RUN:-r1}", "--connect", "tcp/router:7447",
              "--task", "${VTT_TASK:-reach}", "--run-dir", "/runs/${VTT_RUN:-r1}", "--resume-if-any",
              "--device", "${VTT_LEARNER_DEVICE:-cpu}", "--threads", "2",
              "--min-steps", "1000", "--pretrain", "300", "--steps", "1000000",
              "--weights-key", "/keys/weights.key",
              "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
    volumes: ["learner-runs:/runs", "weights-key:/keys:ro"]
    depends_on:
      router: { condition: service_healthy }
      weights-key: { condition: service_completed_successfully }
    healthcheck: *metrics-health

  actor:                   # docker compose ... up --scale actor=N
    <<: *vtt
    entrypoint: ["vtt-actor"]   # vtt actor with the container's hostname as id, its own seed
    command: ["--run", "${VTT_RUN:-r1}", "--connect", "tcp/router:7447",
              "--task", "${VTT_TASK:-reach}", "--num-envs", "2",
              "--weights-key", "/keys/weights.key",
              "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
    volumes: ["weights-key:/keys:ro"]
    depends_on:
      router: { condition: service_healthy }
      weights-key: { condition: service_completed_successfully }
    healthcheck: *metrics-health

  prometheus:
    image: prom/prometheus:v2.53.2
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=15d"]
    volumes:
      - ./prometheus/compose.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports: ["9090:9090"]
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.2.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/vtt/vtt-slac.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/vtt-slac.json:/var/lib/grafana/dashboards/vtt/vtt-slac.json:ro
      - grafana-data:/var/lib/grafana
    ports: ["3000:3000"]
    depends_on: [prometheus]
    restart: unless-stopped

volumes:
  replay-data: {}
  learner-runs: {}
  weights-key: {}
  prometheus-data: {}
  grafana-data: {}
