"""Fixtures for a real, throw-away PostgreSQL (no mocks): one cluster per test session.

Each test gets an empty database of its own (``postgres_url``), so no test sees another's state.
``HAGIL_TEST_POSTGRES_URL`` points the tests at an existing server instead (a superuser URL).
The cluster itself: tests/pgcluster.py.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from hagil_tools.bench.pgcluster import PG_BIN, Cluster, throwaway_postgres

HAVE_POSTGRES = PG_BIN is not None or bool(os.environ.get("HAGIL_TEST_POSTGRES_URL"))
needs_postgres = pytest.mark.skipif(
    not HAVE_POSTGRES, reason="PostgreSQL not installed (scripts/install.sh --test-tools installs it)"
)


@pytest.fixture(scope="session")
def postgres_cluster() -> Iterator[Cluster]:
    external = os.environ.get("HAGIL_TEST_POSTGRES_URL")
    if external:
        yield Cluster(external=external)
        return
    if PG_BIN is None:
        pytest.skip("PostgreSQL not installed (scripts/install.sh --test-tools installs it)")
    with throwaway_postgres() as cluster:
        yield cluster


@pytest.fixture
def postgres_url(postgres_cluster: Cluster) -> str:
    """A fresh, empty database on the session's cluster."""
    return postgres_cluster.create_database()
