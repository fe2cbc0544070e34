# Headless: DNS returns every ready pod, so clients balance themselves (client-side round_robin):
#   HagilClient("dns:///hagil.NAMESPACE.svc.cluster.local:50051")
# A gRPC connection is long-lived; a ClusterIP Service would pin each client to one pod.
apiVersion: v1
kind: Service
metadata:
  name: hagil
  labels:
    app.kubernetes.io/name: hagil
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: hagil
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
