# VTT-SLAC on Kubernetes: the base of every overlay (deploy/k8s/overlays/*). Render or apply
# as it is:
#   kubectl kustomize deploy/k8s/overlays/cpu        kubectl apply -k deploy/k8s/overlays/cpu
# The router configs and the Grafana dashboard live in this folder (zenohd/, grafana/), which
# kustomize's default load restrictor requires; deploy/zenohd/ and deploy/grafana/vtt-slac.json
# are links to them, so one file is the source of truth for compose, Kubernetes and bare hosts.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: vtt
labels:
  - pairs:
      app.kubernetes.io/part-of: vtt-slac
resources:
  - namespace.yaml
  - router.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
configMapGenerator:
  # what every role agrees on: the run id, the task and the router's endpoint; the pods read
  # them as $(VTT_RUN), $(VTT_TASK), $(VTT_ROUTER) in their args
  - name: vtt-run
    literals:
      - VTT_RUN=r1
      - VTT_TASK=reach
      - VTT_ROUTER=tcp/vtt-router:7447
  # the router's configs (vtt router --config /etc/vtt/zenohd/<file>) and the client side
  # of TLS (--zenoh-config /etc/vtt/zenohd/client-tls.json5)
  - name: vtt-zenohd
    files:
      - zenohd/router.json5
      - zenohd/router-tls.json5
      - zenohd/client-tls.json5
  # the Grafana dashboard, for Grafana's dashboard sidecar (label grafana_dashboard=1)
  - name: vtt-grafana-dashboard
    files:
      - grafana/vtt-slac.json
    options:
      labels:
        grafana_dashboard: "1"
