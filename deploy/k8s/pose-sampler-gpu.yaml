# GPU pose samplers, on nodes with an NVIDIA GPU (NVIDIA device plugin / GPU operator,
# whose feature discovery labels such nodes nvidia.com/gpu.present=true). Scale to 0 on a
# cluster without GPUs; they serve the same key as the CPU samplers.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pose-sampler-gpu
  labels: {app.kubernetes.io/name: pose-sampler, app.kubernetes.io/part-of: rebartie}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: pose-sampler, rebartie/device: cuda}
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pose-sampler
        app.kubernetes.io/part-of: rebartie
        rebartie/device: cuda
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: pose-sampler
          image: rebartie/pose-sampler:0.1.0-cuda
          envFrom:
            - configMapRef: {name: rebartie-bus}
          env:
            - {name: REBARTIE_DEVICE, value: cuda}
          livenessProbe:
            exec:
              command: ["python", "/opt/rebartie/healthcheck.py", "bus", "pose_sampler"]
            initialDelaySeconds: 120
            periodSeconds: 30
            timeoutSeconds: 15
          resources:
            requests: {cpu: "1", memory: 4Gi}
            limits: {memory: 16Gi, nvidia.com/gpu: 1}
