"""Shared fixtures: a throw-away PostgreSQL cluster (``postgres_cluster``, ``postgres_url``)."""

pytest_plugins = ["postgres_cluster"]
