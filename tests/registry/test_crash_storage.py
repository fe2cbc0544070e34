"""Disk full and unwritable data directory: AddClass fails with a clear status, nothing is
committed, the current version keeps serving, and teaching works again once storage recovers.

Three ways to break storage: errors injected at the registry's fault points (ENOSPC while a file is
written, and inside the catalogue transaction), a file where the blob store's temp directory should
be (a real ENOTDIR from the OS), and, where this process may mount file systems (root), a real
tiny tmpfs that is filled up (a real ENOSPC). A read-only data directory is injected (EROFS): chmod
does not stop root, and a file system with the open catalogue on it cannot be remounted read-only.
"""

from __future__ import annotations

import contextlib
import errno
import shutil
import subprocess
from pathlib import Path

import pytest
from hardening_helpers import hands, running, settings

from hagil_client import (
    NO_RETRY,
    FailedPreconditionError,
    HagilClient,
    ResourceExhaustedError,
)
from hagil_service.registry.faults import set_faults


@contextlib.contextmanager
def taught_server(data_root: Path):
    with running(settings(data_root)) as srv:
        client = HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60)
        client.add_class({"a": hands("a"), "b": hands("b")})
        try:
            yield srv, client
        finally:
            client.close()


def state(srv, client) -> tuple:
    """What must not change: the catalogue, and what Predict answers."""
    catalogue = [(m.model_id, m.current_version, m.num_versions) for m in srv.manager.registry.list_models()]
    answer = client.predict(landmarks=hands("b", 2, seed=4))
    return catalogue, answer.model_version, [h.label for h in answer.hands]


@pytest.mark.parametrize(
    ("point", "action", "error", "text"),
    [
        ("blob.write", "enospc", ResourceExhaustedError, "the registry's storage is full"),
        ("catalogue.commit", "enospc", ResourceExhaustedError, "the registry's storage is full"),
        ("blob.write", "erofs", FailedPreconditionError, "storage cannot be written: Read-only file system"),
        ("catalogue.commit", "eio", FailedPreconditionError, "storage cannot be written: Input/output error"),
    ],
)
def test_storage_failures_injected(tmp_path, point, action, error, text):
    with taught_server(tmp_path) as (srv, client):
        before = state(srv, client)
        set_faults({point: action})
        try:
            with pytest.raises(error, match=f"nothing was committed: .*{text}"):
                client.add_class({"c": hands("c")})
            with pytest.raises(error, match=text):
                client.add_class({"c": hands("c")})  # and again: nothing half-done in between
        finally:
            set_faults(None)
        assert state(srv, client) == before == (before[0], 1, ["b", "b"])
        assert client.add_class({"c": hands("c")}).version == 2  # storage back: teaching works


def test_file_where_a_directory_should_be(tmp_path):
    with taught_server(tmp_path) as (srv, client):
        before = state(srv, client)
        tmp_dir = tmp_path / "data" / "blobs" / ".tmp"
        shutil.rmtree(tmp_dir)
        tmp_dir.write_text("not a directory")
        with pytest.raises(FailedPreconditionError, match="storage cannot be written: Not a directory"):
            client.add_class({"c": hands("c")})
        assert state(srv, client) == before
        tmp_dir.unlink()
        tmp_dir.mkdir()
        assert client.add_class({"c": hands("c")}).version == 2


@pytest.fixture
def tiny_fs(tmp_path):
    """A 4 MiB tmpfs (skipped where this process may not mount one)."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    run = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True)
    if run.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {run.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(path: Path) -> Path:
    filler = path / "filler"
    with filler.open("wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    return filler


def test_real_disk_full(tiny_fs):
    with taught_server(tiny_fs) as (srv, client):
        before = state(srv, client)
        filler = fill(tiny_fs)
        with pytest.raises(ResourceExhaustedError, match="storage is full"):
            client.add_class({"c": hands("c")})
        assert state(srv, client) == before
        filler.unlink()
        assert client.add_class({"c": hands("c")}).version == 2
