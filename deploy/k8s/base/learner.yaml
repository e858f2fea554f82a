# The learner: one pod (Recreate: never two learners of a run), checkpoints on a
# PersistentVolumeClaim; --resume-if-any continues from them after a restart (a fresh volume
# starts fresh). overlays/gpu puts it on a GPU.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-learner
  labels: { app.kubernetes.io/name: vtt-learner, app.kubernetes.io/component: learner }
spec:
  replicas: 1
  strategy: { type: Recreate }
  selector:
    matchLabels: { app.kubernetes.io/name: vtt-learner }
  template:
    metadata:
      labels: { app.kubernetes.io/name: vtt-learner, app.kubernetes.io/component: learner }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001 }
      terminationGracePeriodSeconds: 120   # SIGTERM: the update finishes, a checkpoint is written
      containers:
        - name: learner
          image: vtt-slac:cpu
          command: ["vtt"]
          args: ["learner", "--run", "$(VTT_RUN)", "--connect", "$(VTT_ROUTER)",
                 "--task", "$(VTT_TASK)", "--run-dir", "/runs/$(VTT_RUN)", "--resume-if-any",
                 "--threads", "2", "--min-steps", "1000", "--pretrain", "300",
                 "--steps", "1000000",
                 "--metrics-port", "9100", "--metrics-addr", "0.0.0.0"]
          envFrom:
            - configMapRef: { name: vtt-run }
          env:
            - { name: OMP_NUM_THREADS, value: "2" }
          ports:
            - { name: metrics, containerPort: 9100, protocol: TCP }
          startupProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 10
          livenessProbe:
            httpGet: { path: /metrics, port: metrics }
            periodSeconds: 20
            failureThreshold: 6     # a paper-size update on CPU takes seconds
          resources:
            requests: { cpu: "2", memory: 4Gi }
            limits: { memory: 8Gi }
          volumeMounts:
            - { name: runs, mountPath: /runs }
      volumes:
        - name: runs
          persistentVolumeClaim: { claimName: vtt-learner-runs }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: vtt-learner-runs
  labels: { app.kubernetes.io/name: vtt-learner }
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests: { storage: 5Gi }
---
apiVersion: v1
kind: Service
metadata:
  name: vtt-learner
  labels: { app.kubernetes.io/name: vtt-learner }
spec:
  selector: { app.kubernetes.io/name: vtt-learner }
  ports:
    - { name: metrics, port: 9100, targetPort: metrics, protocol: TCP }
