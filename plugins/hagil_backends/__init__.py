"""Built-in landmark backends, registered in the ``hagil.landmark_backends`` entry-point group."""
