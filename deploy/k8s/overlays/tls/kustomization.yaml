# Mutual TLS and per-role access control (deploy/zenohd/router-tls.json5): the router
# refuses a client without a certificate from the run's CA, and an actor may only send its
# chunks and receive acks and weights. Make the secrets first, one per role, each with the
# CA and the role's certificate (CN=<role>; the router's with DNS:vtt-router in its SAN):
#   kubectl -n vtt create secret generic vtt-tls-router  --from-file=ca.pem --from-file=cert.pem=router/cert.pem  --from-file=key.pem=router/key.pem
#   kubectl -n vtt create secret generic vtt-tls-replay  --from-file=ca.pem --from-file=cert.pem=replay/cert.pem  --from-file=key.pem=replay/key.pem
#   kubectl -n vtt create secret generic vtt-tls-learner --from-file=ca.pem --from-file=cert.pem=learner/cert.pem --from-file=key.pem=learner/key.pem
#   kubectl -n vtt create secret generic vtt-tls-actor   --from-file=ca.pem --from-file=cert.pem=actor/cert.pem   --from-file=key.pem=actor/key.pem
# and the key the learner signs its weights with, which every actor checks:
#   vtt weights-key new weights.key
#   kubectl -n vtt create secret generic vtt-weights-key --from-file=weights.key
#   kubectl apply -k deploy/k8s/overlays/tls   (or kubectl kustomize ... to look first)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
replicas:
  - name: vtt-actor
    count: 4
configMapGenerator:
  - name: vtt-run
    behavior: merge
    literals:
      - VTT_ROUTER=tls/vtt-router:7447
patches:
  - path: router-tls.yaml
  - path: client-certs.yaml
  - path: weights-key.yaml
  # every client reads the client side of TLS (its certificate at /etc/vtt/tls/client/)
  - target: { kind: StatefulSet, name: vtt-replay }
    patch: &zenoh-config |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --zenoh-config
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: /etc/vtt/zenohd/client-tls.json5
  - target: { kind: Deployment, name: vtt-learner }
    patch: *zenoh-config
  - target: { kind: Deployment, name: vtt-actor }
    patch: *zenoh-config
  # the learner signs its weights, the actors check them (weights-key.yaml mounts the key)
  - target: { kind: Deployment, name: vtt-learner }
    patch: &weights-key |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --weights-key
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: /etc/vtt/weights/weights.key
  - target: { kind: Deployment, name: vtt-actor }
    patch: *weights-key
