# Grafana dashboard provider: loads every dashboard JSON of deploy/grafana/dashboards, mounted
# at /var/lib/grafana/dashboards.
apiVersion: 1
providers:
  - name: sacmrl
    folder: sacmrl
    type: file
    disableDeletion: false
    allowUiUpdates: true
    options:
      path: /var/lib/grafana/dashboards
      foldersFromFilesStructure: false
