# Placeholder values: replace them (or create the Secret with kubectl, see kustomization.yaml).
apiVersion: v1
kind: Secret
metadata:
  name: hagil-secrets
type: Opaque
stringData:
  registry-url: postgresql://hagil:CHANGE-ME@postgres:5432/hagil
  token: CHANGE-ME-to-a-random-token
