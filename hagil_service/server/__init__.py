"""The gRPC front: the servicer over one ModelManager that wires the serving, training and lifecycle
parts, with health, reflection, authentication (``security/``) and the web console (``console/``)."""
