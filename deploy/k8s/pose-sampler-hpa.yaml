# More CPU pose samplers under load: the sequencer's dispatch (rebartie.shared.dispatch)
# sends each query to the least busy replica and splits a job's crops over idle ones, so a
# new replica takes work as soon as its liveliness token is on the bus; a replica removed
# mid-query has its work sent to another. Scale by hand: kubectl -n rebartie scale
# deployment/pose-sampler --replicas=4. Needs the metrics server for CPU utilisation.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: pose-sampler
  labels: {app.kubernetes.io/name: pose-sampler, app.kubernetes.io/part-of: rebartie}
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: pose-sampler
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300  # models take a while to load: keep replicas a while
