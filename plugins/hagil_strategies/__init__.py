"""Built-in continual-learning strategies, registered in the ``hagil.strategies`` entry-point group."""
