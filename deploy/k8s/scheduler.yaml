# The scheduler: CEM task distribution, leases, outcomes. One replica; its state file (φ, CEM
# round, leases) lives on a persistent volume so a rescheduled pod loses nothing.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sacmrl-scheduler-state
  labels:
    app: sacmrl-scheduler
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sacmrl-scheduler
  labels:
    app: sacmrl-scheduler
    app.kubernetes.io/part-of: sacmrl
spec:
  replicas: 1
  strategy:
    type: Recreate          # one writer of the state file at a time
  selector:
    matchLabels:
      app: sacmrl-scheduler
  template:
    metadata:
      labels:
        app: sacmrl-scheduler
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9101"
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 15
      containers:
        - name: scheduler
          image: sacmrl-scheduler
          args:
            - --config=/etc/sacmrl-k8s/cluster.toml
            - --listen=0.0.0.0:50051
            - --state-file=/var/lib/sacmrl/run/scheduler-state.json
            - --metrics-listen=0.0.0.0:9101
            - --tls-cert=/etc/sacmrl-tls/server.pem
            - --tls-key=/etc/sacmrl-tls/server.key
            - --worker-token-file=/etc/sacmrl-tokens/worker.token
            - --admin-token-file=/etc/sacmrl-tokens/admin.token
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9101
          # TCP probes: the kubelet's gRPC probe speaks no TLS (health itself needs no token).
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
          volumeMounts:
            - name: config
              mountPath: /etc/sacmrl-k8s
              readOnly: true
            - name: state
              mountPath: /var/lib/sacmrl/run
            - name: tls
              mountPath: /etc/sacmrl-tls
              readOnly: true
            - name: tokens
              mountPath: /etc/sacmrl-tokens
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: sacmrl-server-tls
            defaultMode: 0440
        - name: tokens
          secret:
            secretName: sacmrl-tokens
            defaultMode: 0440
        - name: config
          configMap:
            name: sacmrl-config
        - name: state
          persistentVolumeClaim:
            claimName: sacmrl-scheduler-state
---
apiVersion: v1
kind: Service
metadata:
  name: sacmrl-scheduler
  labels:
    app: sacmrl-scheduler
spec:
  selector:
    app: sacmrl-scheduler
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9101
      targetPort: metrics
