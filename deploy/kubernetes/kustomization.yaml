# hagil-service on Kubernetes: N replicas sharing one PostgreSQL registry.
#   kubectl create secret generic hagil-secrets \
#     --from-literal=registry-url='postgresql://hagil:PASSWORD@postgres.example:5432/hagil' \
#     --from-literal=token="$(openssl rand -hex 16)"     # or edit secret.yaml
#   kubectl apply -k deploy/kubernetes/
# Not applied in this repository's CI (no cluster): tests/project/test_deploy_kubernetes.py checks the files.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
# commonLabels (not the newer `labels:`) so that Debian's kubectl 1.20 (kubernetes-client, kustomize v2),
# which `scripts/install.sh --test-tools` installs, builds it as well as current kubectl does.
commonLabels:
  app.kubernetes.io/part-of: hagil-service
resources:
  - configmap.yaml
  - secret.yaml
  - deployment.yaml
  - service.yaml
  - pdb.yaml
