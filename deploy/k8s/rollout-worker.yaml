# Rollout workers: a Deployment to scale freely (`kubectl -n sacmrl scale
# deployment/sacmrl-rollout-worker --replicas=N`). Stateless; they fetch the env and worker
# settings from the scheduler and stream trajectories to the learner over gRPC. On SIGTERM a
# worker finishes its step, pushes and reports what is done, abandons the rest and says it is
# leaving, within --grace-s (kept below terminationGracePeriodSeconds).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sacmrl-rollout-worker
  labels:
    app: sacmrl-rollout-worker
    app.kubernetes.io/part-of: sacmrl
spec:
  replicas: 4
  selector:
    matchLabels:
      app: sacmrl-rollout-worker
  template:
    metadata:
      labels:
        app: sacmrl-rollout-worker
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9103"
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 30
      containers:
        - name: rollout-worker
          image: sacmrl-rollout-worker
          args:
            - --scheduler=https://sacmrl-scheduler:50051
            - --learner=https://sacmrl-learner:50052
            - --transport=grpc
            - --grace-s=20
            - --metrics-listen=0.0.0.0:9103
            - --tls-ca=/etc/sacmrl-worker/ca.pem
            - --token-file=/etc/sacmrl-worker/worker.token
          ports:
            - name: metrics
              containerPort: 9103
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 1Gi
          # Only the CA and the worker token: no server key, no admin token.
          volumeMounts:
            - name: credentials
              mountPath: /etc/sacmrl-worker
              readOnly: true
      volumes:
        - name: credentials
          secret:
            secretName: sacmrl-worker-credentials
            defaultMode: 0440
