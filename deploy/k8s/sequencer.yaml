# The job API. One replica with the default SQLite store on its volume; for more, set
# REBARTIE_DATABASE_URL (from the secret rebartie-database, key url) to a PostgreSQL
# database and give the data volume a ReadWriteMany storage class (the replicas share
# the uploaded scans and the recordings).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sequencer
  labels: {app.kubernetes.io/name: sequencer, app.kubernetes.io/part-of: rebartie}
spec:
  replicas: 1
  strategy: {type: Recreate}  # SQLite: one writer on the volume at a time
  selector:
    matchLabels: {app.kubernetes.io/name: sequencer}
  template:
    metadata:
      labels: {app.kubernetes.io/name: sequencer, app.kubernetes.io/part-of: rebartie}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: sequencer
          image: rebartie/sequencer:0.1.0
          envFrom:
            - configMapRef: {name: rebartie-bus}
          env:
            - {name: REBARTIE_HOST, value: 0.0.0.0}
            - {name: REBARTIE_PORT, value: "8000"}
            - {name: REBARTIE_DATA_DIR, value: /var/lib/rebartie}
            - name: REBARTIE_DATABASE_URL
              valueFrom:
                secretKeyRef: {name: rebartie-database, key: url, optional: true}
          ports:
            - {name: http, containerPort: 8000, protocol: TCP}
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 15
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /var/lib/rebartie}
            - {name: recordings, mountPath: /var/lib/rebartie/recordings}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: sequencer-data}
        - name: recordings
          persistentVolumeClaim: {claimName: recordings}
---
apiVersion: v1
kind: Service
metadata:
  name: sequencer
  labels: {app.kubernetes.io/name: sequencer, app.kubernetes.io/part-of: rebartie}
spec:
  selector: {app.kubernetes.io/name: sequencer}
  ports:
    - {name: http, port: 8000, targetPort: http, protocol: TCP}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sequencer-data
  labels: {app.kubernetes.io/part-of: rebartie}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 10Gi}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: recordings
  labels: {app.kubernetes.io/part-of: rebartie}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 50Gi}
