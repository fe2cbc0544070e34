# Replicas of `hagil serve` sharing the PostgreSQL registry. Any replica answers any call: a version
# committed by one is served by all (LISTEN/NOTIFY), one trainer per model (advisory lock).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hagil
  labels:
    app.kubernetes.io/name: hagil
spec:
  replicas: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: hagil
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0   # a new pod is ready before an old one drains
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hagil
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # > server.grace_seconds + server.drain_seconds: the drain finishes before SIGKILL
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: hagil
          image: hagil-service:latest
          imagePullPolicy: IfNotPresent
          command: ["hagil", "serve", "--config", "/etc/hagil/config.yaml"]
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          env:
            - name: HAGIL_REGISTRY__URL
              valueFrom:
                secretKeyRef:
                  name: hagil-secrets
                  key: registry-url
            - name: HAGIL_TOKEN
              valueFrom:
                secretKeyRef:
                  name: hagil-secrets
                  key: token
          # grpc.health.v1 (open without a token): NOT_SERVING while models load and while draining
          startupProbe:
            grpc:
              port: 50051
              service: hagil.v1.GestureService
            periodSeconds: 2
            failureThreshold: 90
          readinessProbe:
            grpc:
              port: 50051
              service: hagil.v1.GestureService
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 3Gi
          volumeMounts:
            - name: config
              mountPath: /etc/hagil
              readOnly: true
            - name: data
              mountPath: /data
      volumes:
        - name: config
          configMap:
            name: hagil-config
        - name: data
          emptyDir: {}
