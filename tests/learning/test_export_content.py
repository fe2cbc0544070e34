"""ExportVersion exports a version's content, not its number: after an erasure rewrote version 1
(in this process or another), its export is of the rewritten bytes; and the server's export of a
version is byte for byte ``hagil export``'s, computed in another process with other thread settings.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from erasure_helpers import MODEL, build_model, open_registry
from hardening_helpers import settings

from hagil_service.api.types import AddClassSpec
from hagil_service.learning.export.onnx_export import export_version, read_metadata
from hagil_service.lifecycle.erasure import erase_subject_everywhere
from hagil_service.server.export import export_served_version
from hagil_service.server.manager import ModelManager


@pytest.fixture
def manager(tmp_path: Path):
    build_model(str(tmp_path / "data"), versions=3)
    m = ModelManager(settings(tmp_path, prediction={"torch_threads": 2}))
    m.start()
    yield m
    m.shutdown()


@pytest.mark.parametrize("eraser", ["this process", "another worker"])
def test_an_export_after_an_erasure_is_of_the_rewritten_version(manager, tmp_path, eraser):
    before = export_served_version(manager, MODEL, 1)
    assert before.content_hash == manager.get_version(MODEL, 1).content_hash
    if eraser == "this process":
        spec = AddClassSpec(MODEL, [], operation="erase", arguments={"subject": "alice"})
        manager.submit_lifecycle(spec).wait(120)
    else:  # a registry handle of its own, as a worker beside this one; no watcher told this one yet
        other = open_registry(str(tmp_path / "data"))
        try:
            assert erase_subject_everywhere(other, MODEL, "alice").rewritten_versions == [1, 2, 3]
        finally:
            other.close()
    rewritten = manager.registry.get(MODEL, 1)
    assert rewritten.content_hash != before.content_hash
    after = export_served_version(manager, MODEL, 1)
    assert after.model != before.model, "ExportVersion served the version as it was before the erasure"
    assert after.content_hash == rewritten.content_hash
    assert read_metadata(after.model)["content_hash"] == rewritten.content_hash
    cli, _ = export_version(manager.registry, MODEL, 1)
    assert after.model == cli


def test_the_server_export_equals_hagil_export_in_another_process_byte_for_byte(manager, tmp_path):
    served = export_served_version(manager, MODEL, 2)
    out = tmp_path / "cli.onnx"
    argv = [
        "export",
        "--data-dir",
        str(tmp_path / "data"),
        "--model",
        MODEL,
        "--version",
        "2",
        "--out",
        str(out),
    ]
    code = (
        "import sys, torch; torch.set_num_threads(3); from hagil_service.cli.main import main; "
        f"sys.exit(main({argv!r}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=_env(threads="3")
    )
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == served.model


def _env(threads: str) -> dict[str, str]:
    import os

    return {
        **os.environ,
        "OMP_NUM_THREADS": threads,
        "OPENBLAS_NUM_THREADS": threads,
        "MKL_NUM_THREADS": threads,
    }
