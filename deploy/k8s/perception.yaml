apiVersion: apps/v1
kind: Deployment
metadata:
  name: perception
  labels: {app.kubernetes.io/name: perception, app.kubernetes.io/part-of: rebartie}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: perception}
  template:
    metadata:
      labels: {app.kubernetes.io/name: perception, app.kubernetes.io/part-of: rebartie}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: perception
          image: rebartie/perception:0.1.0
          envFrom:
            - configMapRef: {name: rebartie-bus}
          livenessProbe:
            exec:
              command: ["python", "/opt/rebartie/healthcheck.py", "bus", "perception"]
            initialDelaySeconds: 60
            periodSeconds: 30
            timeoutSeconds: 15
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 6Gi}
