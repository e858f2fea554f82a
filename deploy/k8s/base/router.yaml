# The Zenoh router: `vtt router` with deploy/zenohd/router.json5 from the vtt-zenohd ConfigMap.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-router
  labels: { app.kubernetes.io/name: vtt-router, app.kubernetes.io/component: router }
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: vtt-router }
  template:
    metadata:
      labels: { app.kubernetes.io/name: vtt-router, app.kubernetes.io/component: router }
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001 }
      containers:
        - name: router
          image: vtt-slac:cpu
          command: ["vtt"]
          args: ["router", "--config", "/etc/vtt/zenohd/router.json5"]
          ports:
            - { name: zenoh, containerPort: 7447, protocol: TCP }
          readinessProbe:
            tcpSocket: { port: zenoh }
            periodSeconds: 5
          livenessProbe:
            tcpSocket: { port: zenoh }
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: { cpu: 100m, memory: 128Mi }
            limits: { memory: 512Mi }
          volumeMounts:
            - { name: zenohd, mountPath: /etc/vtt/zenohd, readOnly: true }
      volumes:
        - name: zenohd
          configMap: { name: vtt-zenohd }
---
apiVersion: v1
kind: Service
metadata:
  name: vtt-router
  labels: { app.kubernetes.io/name: vtt-router }
spec:
  selector: { app.kubernetes.io/name: vtt-router }
  ports:
    - { name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP }
