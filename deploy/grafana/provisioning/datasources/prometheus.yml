# Grafana data source: the Prometheus of deploy/prometheus. The dashboard refers to it by uid.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: sacmrl-prometheus
    type: prometheus
    access: proxy
    # docker compose / Kubernetes service name; use http://127.0.0.1:9090 for a local Prometheus
    url: http://prometheus:9090
    isDefault: true
    jsonData:
      timeInterval: 5s
