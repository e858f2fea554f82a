# The router with router-tls.json5; its certificate and the CA from the vtt-tls-router secret
# at the paths that file names (/etc/vtt/tls/ca.pem, /etc/vtt/tls/router/{cert,key}.pem).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vtt-router
spec:
  template:
    spec:
      containers:
        - name: router
          args: ["router", "--config", "/etc/vtt/zenohd/router-tls.json5"]
          volumeMounts:
            - { name: tls, mountPath: /etc/vtt/tls, readOnly: true }
      volumes:
        - name: tls
          secret:
            secretName: vtt-tls-router
            defaultMode: 0440
            items:
              - { key: ca.pem, path: ca.pem }
              - { key: cert.pem, path: router/cert.pem }
              - { key: key.pem, path: router/key.pem }
