"""Test-wide settings and shared fixtures.

``hagil serve`` serves ``/metrics`` on 127.0.0.1:9464 by default. Test servers (many per run, and
several engineers' runs on one machine) must not fight over that port, so every server a test starts
has metrics off unless its config asks for a port (tests that check metrics ask for port 0).

Fixtures: a throw-away PostgreSQL cluster (``postgres_cluster``, ``postgres_url``).
"""

from __future__ import annotations

import os

os.environ.setdefault("HAGIL_OBSERVABILITY__METRICS_PORT", "off")

# The CLI filters native log lines by putting a pipe on fd 2; tests call the CLI in-process, where
# that would take stderr away from pytest's capture. The test of the filter runs it in a child.
os.environ.setdefault("HAGIL_NATIVE_LOGS", "1")

pytest_plugins = ["postgres_cluster"]
