# The sim actors: `replicas` of them (kubectl scale deployment/vtt-actor --replicas=N, or
# `replicas:` in an overlay). vtt-actor (deploy/docker/vtt-actor) gives each pod its pod name
# as actor id and a seed of its own.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-actor
  labels: { app.kubernetes.io/name: vtt-actor, app.kubernetes.io/component: actor }
spec:
  replicas: 2
  selector:
    matchLabels: { app.kubernetes.io/name: vtt-actor }
  template:
    metadata:
      labels: { app.kubernetes.io/name: vtt-actor, app.kubernetes.io/component: actor }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001 }
      terminationGracePeriodSeconds: 30    # the outbox drains for up to --drain seconds
      containers:
        - name: actor
          image: vtt-slac:cpu
          command: ["vtt-actor"]
          args: ["--run", "$(VTT_RUN)", "--connect", "$(VTT_ROUTER)", "--task", "$(VTT_TASK)",
                 "--num-envs", "2",
                 "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
          envFrom:
            - configMapRef: { name: vtt-run }
          env:
            - name: VTT_ACTOR_ID
              valueFrom:
                fieldRef: { fieldPath: metadata.name }
            - { name: OMP_NUM_THREADS, value: "1" }
          ports:
            - { name: metrics, containerPort: 9100, protocol: TCP }
          startupProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 5
            failureThreshold: 30
          readinessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 10
          livenessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests: { cpu: "1", memory: 1Gi }
            limits: { memory: 2Gi }
