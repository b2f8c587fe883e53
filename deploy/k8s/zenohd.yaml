# The Zenoh router every service joins as a client; a NodePort (or LoadBalancer) would let
# pose samplers outside the cluster join it too.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenohd
  labels: {app.kubernetes.io/name: zenohd, app.kubernetes.io/part-of: rebartie}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: zenohd}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenohd, app.kubernetes.io/part-of: rebartie}
    spec:
      containers:
        - name: zenohd
          image: eclipse/zenoh:1.10.2  # the router of eclipse-zenoh==1.10.2
          args: ["-c", "/etc/zenoh/zenohd.json5"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
            - {name: rest, containerPort: 8000, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: "/@/*/router", port: rest}
            periodSeconds: 20
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {memory: 512Mi}
          volumeMounts:
            - {name: config, mountPath: /etc/zenoh, readOnly: true}
      volumes:
        - name: config
          configMap: {name: zenohd-config}
---
apiVersion: v1
kind: Service
metadata:
  name: zenohd
  labels: {app.kubernetes.io/name: zenohd, app.kubernetes.io/part-of: rebartie}
spec:
  selector: {app.kubernetes.io/name: zenohd}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
