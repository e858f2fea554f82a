# Everything on CPUs: router, replay, learner and 4 sim actors.
#   kubectl apply -k deploy/k8s/overlays/cpu   (or kubectl kustomize ... to look first)
#   kubectl -n vtt scale deployment/vtt-actor --replicas=8
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
replicas:
  - name: vtt-actor
    count: 4
