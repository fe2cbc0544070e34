"""Bounds on what a caller can make the server do: request and answer sizes, deadlines, streams and
connections per caller."""
