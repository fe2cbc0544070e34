"""HAGIL's benchmarks and the paper's reproduction (`hagil bench`, `hagil reproduce`, `hagil experiment`)."""
