# The replay: a StatefulSet, its segment log on a PersistentVolumeClaim (a restarted pod
# reloads it; the actors resend what was not acked). --min-size equals the learner's
# --min-steps; --samples-per-insert = the learning recipe's 0.5 iterations per env step x 128
# windows (services/run_spec.py's LEARN_RECIPE; tests/deploy/test_deploy_manifests.py).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: vtt-replay
  labels: { app.kubernetes.io/name: vtt-replay, app.kubernetes.io/component: replay }
spec:
  serviceName: vtt-replay
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: vtt-replay }
  template:
    metadata:
      labels: { app.kubernetes.io/name: vtt-replay, app.kubernetes.io/component: replay }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001 }
      terminationGracePeriodSeconds: 60
      containers:
        - name: replay
          image: vtt-slac:cpu
          command: ["vtt"]
          args: ["replay", "--run", "$(VTT_RUN)", "--mode", "client", "--connect", "$(VTT_ROUTER)",
                 "--task", "$(VTT_TASK)", "--data-dir", "/data/replay",
                 "--capacity-steps", "100000", "--min-size", "1000",
                 "--samples-per-insert", "64.0",
                 "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
          envFrom:
            - configMapRef: { name: vtt-run }
          env:
            - { name: OMP_NUM_THREADS, value: "1" }
          ports:
            - { name: metrics, containerPort: 9100, protocol: TCP }
          startupProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 5
            failureThreshold: 60      # reloading a large segment log takes a while
          readinessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 10
          livenessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests: { cpu: "1", memory: 3Gi }   # 100,000 steps of 84x84 RGB: ~2.1 GB
            limits: { memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: { storage: 10Gi }
---
apiVersion: v1
kind: Service
metadata:
  name: vtt-replay
  labels: { app.kubernetes.io/name: vtt-replay }
spec:
  clusterIP: None   # the StatefulSet's governing service; the replay talks over the router
  selector: { app.kubernetes.io/name: vtt-replay }
  ports:
    - { name: metrics, port: 9100, targetPort: metrics, protocol: TCP }
