# The weights key (vtt weights-key new): the learner signs every Weights message with it and
# every actor acts only on weights that verify (docs/OPERATIONS.md, "Who may send weights").
# Both read it from the secret vtt-weights-key at /etc/vtt/weights/weights.key.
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
            - { name: weights-key, mountPath: /etc/vtt/weights, readOnly: true }
      volumes:
        - name: weights-key
          secret:
            secretName: vtt-weights-key
            defaultMode: 0440
            items:
              - { key: weights.key, path: weights.key }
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
            - { name: weights-key, mountPath: /etc/vtt/weights, readOnly: true }
      volumes:
        - name: weights-key
          secret:
            secretName: vtt-weights-key
            defaultMode: 0440
            items:
              - { key: weights.key, path: weights.key }
