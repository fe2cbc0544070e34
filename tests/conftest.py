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

# ----- no hangs: a stack dump, then the test fails ---------------------------------------------
# pytest-timeout (pyproject.toml: --timeout=300, method=thread) dumps every thread's stack and ends
# the run of a test stuck past its limit; tests that truly need longer say so with
# @pytest.mark.timeout(N). faulthandler also dumps on a fatal signal (SIGSEGV, SIGABRT).
import faulthandler  # noqa: E402

import pytest  # noqa: E402

faulthandler.enable(all_threads=True)
SLOW_TIMEOUT = 900  # tests marked slow (real data, many trainings) keep the limit they had


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT))


# ----- no silent skips in CI -----------------------------------------------------------------------
# .ci/run sets HAGIL_TEST_STRICT=1: there, a skipped test fails (with its reason), so a missing
# dependency (PostgreSQL, ../shared/datasets, the C++ toolchain) cannot leave a green run that
# tested less. On a developer's machine skips stay allowed.
STRICT = os.environ.get("HAGIL_TEST_STRICT", "") == "1"


def _strict_failure(report: pytest.TestReport | pytest.CollectReport) -> None:
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"skipped under HAGIL_TEST_STRICT=1 (nothing may skip in CI): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped and not hasattr(report, "wasxfail"):
        _strict_failure(report)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector):  # type: ignore[no-untyped-def]
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped:  # a whole module skipped (importorskip at its top)
        _strict_failure(report)
