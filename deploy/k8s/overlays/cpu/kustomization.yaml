# Everything on CPUs: router, replay, learner and 4 sim actors.
#   kubectl kustomize --load-restrictor LoadRestrictionsNone deploy/k8s/overlays/cpu | kubectl apply -f -
#   kubectl -n vtt scale deployment/vtt-actor --replicas=8
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
replicas:
  - name: vtt-actor
    count: 4
