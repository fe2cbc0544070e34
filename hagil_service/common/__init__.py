"""What every package shares: errors and their gRPC status codes, class-name rules, plugin
discovery by entry point, the confusion matrix and the interceptor base. Imports nothing else of
the project."""
