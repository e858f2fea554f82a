# Grafana dashboard provider for deploy/compose.yaml: deploy/grafana/vtt-slac.json is mounted
# at /var/lib/grafana/dashboards/vtt/
apiVersion: 1
providers:
  - name: vtt
    folder: VTT-SLAC
    type: file
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards/vtt
