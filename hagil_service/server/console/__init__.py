"""The web console: pages for eyes (models, classes, evaluate, teach, live predict) and the HTTP/JSON
API they use, served by ``hagil serve --console-port``. The API forwards every call to the running
gRPC server, so tokens, roles, scopes and limits are the gRPC service's own (docs/CONSOLE.md)."""
