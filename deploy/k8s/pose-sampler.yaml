# CPU pose samplers: the sequencer sends each query to the least busy replica (instance
# keys, rebartie.shared.dispatch); pose-sampler-hpa.yaml scales them on CPU.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pose-sampler
  labels: {app.kubernetes.io/name: pose-sampler, app.kubernetes.io/part-of: rebartie}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: pose-sampler, rebartie/device: cpu}
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pose-sampler
        app.kubernetes.io/part-of: rebartie
        rebartie/device: cpu
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: pose-sampler
          image: rebartie/pose-sampler:0.1.0-cpu
          envFrom:
            - configMapRef: {name: rebartie-bus}
          env:
            - {name: REBARTIE_DEVICE, value: cpu}
          livenessProbe:
            exec:
              command: ["python", "/opt/rebartie/healthcheck.py", "bus", "pose_sampler"]
            initialDelaySeconds: 120
            periodSeconds: 30
            timeoutSeconds: 15
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 8Gi}
