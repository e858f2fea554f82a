# The learner on one NVIDIA GPU (the CUDA image: docker build --build-arg VARIANT=cuda
# -t vtt-slac:cuda), the actors on CPUs. Needs the NVIDIA device plugin (nvidia.com/gpu).
#   kubectl apply -k deploy/k8s/overlays/gpu   (or kubectl kustomize ... to look first)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
replicas:
  - name: vtt-actor
    count: 8
patches:
  - target: { kind: Deployment, name: vtt-learner }
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --device
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: cuda
  - target: { kind: Deployment, name: vtt-learner }
    patch: |-
      apiVersion: apps/v1
      kind: Deployment
      metadata:
        name: vtt-learner
      spec:
        template:
          spec:
            tolerations:
              - { key: nvidia.com/gpu, operator: Exists, effect: NoSchedule }
            containers:
              - name: learner
                image: vtt-slac:cuda
                resources:
                  requests: { cpu: "4", memory: 8Gi, nvidia.com/gpu: "1" }
                  limits: { memory: 16Gi, nvidia.com/gpu: "1" }
