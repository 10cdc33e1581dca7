apiVersion: 1
providers:
  - name: PlugWatch
    folder: PlugWatch
    type: file
    disableDeletion: true
    options:
      path: /var/lib/grafana/dashboards
