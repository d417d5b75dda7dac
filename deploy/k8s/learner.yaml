# The learner: tch training, policy snapshots, Act for external simulators. A StatefulSet of one
# with a persistent volume for its run directory: checkpoints, training.csv, snapshots. A
# restarted pod resumes from <out>/checkpoint. Workers reach it over gRPC (pods share no
# /dev/shm), so its iceoryx2 ingest is off.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: sacmrl-learner
  labels:
    app: sacmrl-learner
    app.kubernetes.io/part-of: sacmrl
spec:
  serviceName: sacmrl-learner
  replicas: 1
  selector:
    matchLabels:
      app: sacmrl-learner
  template:
    metadata:
      labels:
        app: sacmrl-learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9102"
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: sacmrl-learner
          args:
            - --config=/etc/sacmrl-k8s/cluster.toml
            - --out=/var/lib/sacmrl/run
            - --listen=0.0.0.0:50052
            - --scheduler=https://sacmrl-scheduler:50051
            - --shm=false
            - --max-workers=256
            - --metrics-listen=0.0.0.0:9102
            - --tls-cert=/etc/sacmrl-tls/server.pem
            - --tls-key=/etc/sacmrl-tls/server.key
            - --tls-ca=/etc/sacmrl-tls/ca.pem
            - --worker-token-file=/etc/sacmrl-tokens/worker.token
            - --admin-token-file=/etc/sacmrl-tokens/admin.token
            - --token-file=/etc/sacmrl-tokens/worker.token
          ports:
            - name: grpc
              containerPort: 50052
            - name: metrics
              containerPort: 9102
          # TCP probes: the kubelet's gRPC probe speaks no TLS (health itself needs no token).
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: grpc
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - name: config
              mountPath: /etc/sacmrl-k8s
              readOnly: true
            - name: checkpoints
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
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
---
apiVersion: v1
kind: Service
metadata:
  name: sacmrl-learner
  labels:
    app: sacmrl-learner
spec:
  selector:
    app: sacmrl-learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
    - name: metrics
      port: 9102
      targetPort: metrics
