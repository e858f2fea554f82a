# Each client's certificate (CN = its role, the router's ACL subject) and the CA from its
# secret at the paths client-tls.json5 names; client-tls.json5 itself from vtt-zenohd.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: vtt-replay
spec:
  template:
    spec:
      containers:
        - name: replay
          volumeMounts:
            - { name: tls, mountPath: /etc/vtt/tls, readOnly: true }
            - { name: zenohd, mountPath: /etc/vtt/zenohd, readOnly: true }
      volumes:
        - name: tls
          secret:
            secretName: vtt-tls-replay
            defaultMode: 0440
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: cert.pem, path: client/cert.pem }
              - { key: key.pem, path: client/key.pem }
        - name: zenohd
          configMap: { name: vtt-zenohd }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-learner
spec:
  template:
    spec:
      containers:
        - name: learner
          volumeMounts:
            - { name: tls, mountPath: /etc/vtt/tls, readOnly: true }
            - { name: zenohd, mountPath: /etc/vtt/zenohd, readOnly: true }
      volumes:
        - name: tls
          secret:
            secretName: vtt-tls-learner
            defaultMode: 0440
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: cert.pem, path: client/cert.pem }
              - { key: key.pem, path: client/key.pem }
        - name: zenohd
          configMap: { name: vtt-zenohd }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-actor
spec:
  template:
    spec:
      containers:
        - name: actor
          volumeMounts:
            - { name: tls, mountPath: /etc/vtt/tls, readOnly: true }
            - { name: zenohd, mountPath: /etc/vtt/zenohd, readOnly: true }
      volumes:
        - name: tls
          secret:
            secretName: vtt-tls-actor
            defaultMode: 0440
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: cert.pem, path: client/cert.pem }
              - { key: key.pem, path: client/key.pem }
        - name: zenohd
          configMap: { name: vtt-zenohd }
