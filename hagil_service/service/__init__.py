"""The gRPC service: ModelManager (models, versions, training queues) and a thin transport over it.

Import the pieces from their modules (``hagil_service.service.manager`` and so on); this package
module stays empty so that importing the servicer or the client-side error table pulls in no torch.
"""
