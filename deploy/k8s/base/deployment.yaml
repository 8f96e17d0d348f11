# The grasp server: `ffhflow serve` (REST on 8000, gRPC on 8001) from the Dockerfile's
# `runtime` target. Probes follow serving conventions section 4:
#   startupProbe   /v2/health/ready  model load + warm-up (up to 5 min) before the others start
#   readinessProbe /v2/health/ready  every model loaded and warmed up, not draining
#   livenessProbe  /v2/health/live   the process answers (cheap; never depends on models)
# Shutdown: preStop sleeps 5 s so the endpoint leaves the Services / load balancers first,
# then SIGTERM makes the server report not-ready and drain for FFHFLOW_DRAIN_TIMEOUT_S (30 s);
# 5 + 30 < terminationGracePeriodSeconds (40), after which Kubernetes sends SIGKILL.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ffhflow-server
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: ffhflow-service
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ffhflow-service
        app.kubernetes.io/component: server
    spec:
      terminationGracePeriodSeconds: 40
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: server
          image: ffhflow-service:latest
          imagePullPolicy: IfNotPresent
          command: ["ffhflow"]
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 8001
              protocol: TCP
          envFrom:
            - configMapRef:
                name: ffhflow-server
            - secretRef:
                name: ffhflow-server-secrets
                optional: true
          env:
            # onnxruntime's OpenMP pool: the intra-op threads are set per session instead
            - name: OMP_NUM_THREADS
              value: "1"
          startupProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
            successThreshold: 1
          livenessProbe:
            httpGet:
              path: /v2/health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
