"""Class lifecycle across versions: erasure of a person's data from a model's whole history."""
