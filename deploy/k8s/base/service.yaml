# One ClusterIP Service for both protocols. gRPC is HTTP/2 with long-lived connections: a plain
# L4 Service balances connections, not calls, so put a gRPC-aware proxy / mesh in front (or
# use client-side balancing) when clients keep one channel open.
apiVersion: v1
kind: Service
metadata:
  name: ffhflow-server
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 8001
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
