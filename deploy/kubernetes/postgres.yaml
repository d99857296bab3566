# PostgreSQL 17 for runs, candidates, steps and the LLM ledger. Its password is the Secret d2c-postgres
# (key "password", from kustomization.yaml's secretGenerator); the data lives on its own volume.
apiVersion: v1
kind: Service
metadata:
  name: d2c-postgres
  labels:
    app.kubernetes.io/name: d2c-postgres
spec:
  selector:
    app.kubernetes.io/name: d2c-postgres
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: d2c-postgres
  labels:
    app.kubernetes.io/name: d2c-postgres
spec:
  serviceName: d2c-postgres
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: d2c-postgres
  template:
    metadata:
      labels:
        app.kubernetes.io/name: d2c-postgres
    spec:
      securityContext:
        fsGroup: 999
      containers:
        - name: postgres
          image: postgres:17-bookworm
          ports:
            - name: postgres
              containerPort: 5432
          env:
            - name: POSTGRES_USER
              value: d2c
            - name: POSTGRES_DB
              value: d2c
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: d2c-postgres
                  key: password
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          readinessProbe:
            exec:
              command: ["pg_isready", "-U", "d2c", "-d", "d2c"]
            periodSeconds: 5
          livenessProbe:
            exec:
              command: ["pg_isready", "-U", "d2c", "-d", "d2c"]
            initialDelaySeconds: 30
            periodSeconds: 10
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: pgdata
              mountPath: /var/lib/postgresql/data
  volumeClaimTemplates:
    - metadata:
        name: pgdata
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 50Gi
