# Who may reach which port (ingress; what the pods dial out to is not restricted here).
# Nothing reaches a sacmrl pod unless a policy below admits it: rollout workers reach the
# scheduler's and the learner's gRPC ports, the learner reaches the scheduler's, and
# Prometheus (pods labelled app.kubernetes.io/name=prometheus in any namespace; adjust to your
# monitoring stack) reaches the metrics ports. External simulators outside the cluster need a
# policy of their own for the learner's and the scheduler's gRPC ports (see deploy/k8s/README.md).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-default-deny-ingress
spec:
  podSelector: {}
  policyTypes: ["Ingress"]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-scheduler-grpc
spec:
  podSelector:
    matchLabels:
      app: sacmrl-scheduler
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app: sacmrl-rollout-worker
        - podSelector:
            matchLabels:
              app: sacmrl-learner
      ports:
        - port: grpc
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-learner-grpc
spec:
  podSelector:
    matchLabels:
      app: sacmrl-learner
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app: sacmrl-rollout-worker
      ports:
        - port: grpc
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-scheduler-metrics
spec:
  podSelector:
    matchLabels:
      app: sacmrl-scheduler
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-learner-metrics
spec:
  podSelector:
    matchLabels:
      app: sacmrl-learner
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: sacmrl-rollout-worker-metrics
spec:
  podSelector:
    matchLabels:
      app: sacmrl-rollout-worker
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
