# The PyBullet sim worker pool (`ffhflow sim-worker`, docs/sim-queue.md) from the Dockerfile's
# `sim` target. It takes jobs from the Redis queue (redis.yaml) that the server submits to
# (FFHFLOW_SIM_QUEUE_URL). --workers N processes, each one single-threaded PyBullet world, so
# N <= the CPU limit. On SIGTERM running jobs get --drain 30 s, then go back to the queue;
# a SIGKILLed worker's jobs run again elsewhere after their lease (30 s). Registered objects
# (--objects DIR) are not mounted here: clients send objects inline, or add a volume and
# `--objects /data/objects` in an overlay.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ffhflow-sim-worker
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: sim-worker
spec:
  replicas: 1
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: ffhflow-service
      app.kubernetes.io/component: sim-worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ffhflow-service
        app.kubernetes.io/component: sim-worker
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
        - name: sim-worker
          image: ffhflow-service-sim:latest
          imagePullPolicy: IfNotPresent
          command: ["ffhflow"]
          args:
            - sim-worker
            - --queue
            - redis://redis:6379/0
            - --queue-name
            - ffhflow_sim
            - --workers
            - "2"
            - --drain
            - "30"
          env:
            - name: OMP_NUM_THREADS
              value: "1"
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
            sizeLimit: 1Gi
