"""The Predict path and what every part behind the servicer shares: the version cache, loaded
versions, the predictor, streams, request limits (``limits/``), image input (``input/``), the
service's errors and lock order.

Import the pieces from their modules; this package module stays empty so that importing the
servicer or the client-side error table pulls in no torch.
"""
