apiVersion: v1
kind: Namespace
metadata:
  name: sacmrl
  labels:
    app.kubernetes.io/part-of: sacmrl
