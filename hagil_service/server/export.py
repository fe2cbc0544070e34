"""ExportVersion for the server: the loaded version exported, a few recent results kept.

Exporting costs tens of milliseconds of CPU and about a megabyte; the last few exports are kept,
so a fleet of robots fetching the same version costs one export. They are keyed by the version's
content (model, version, the learner's content hash, its open-set calibration, target): an erasure
rewrites older versions under the same number, and their next export is of the rewritten bytes.
The export is computed from the registry's bytes as ``hagil export`` does (export_record), so both
give the same bytes. Imported lazily by the servicer, which stays onnx- and torch-free.
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.export.targets import DEFAULT_TARGET, TARGETS

if TYPE_CHECKING:
    from hagil_service.server.manager import ModelManager

FORMATS = ("onnx",)
CACHED = 4


@dataclass(frozen=True)
class ExportedVersion:
    """An exported version; its fields are ExportVersionResponse's, by name (the servicer relies on it)."""

    model_id: str
    version: int
    format: str
    target: str
    model: bytes
    sha256: str
    content_hash: str
    class_names: tuple[str, ...]


_cache: OrderedDict[tuple[str, int, str, str, str], ExportedVersion] = OrderedDict()
_lock = threading.Lock()


def export_served_version(
    manager: ModelManager, model_id: str, version: int = 0, fmt: str = "", target: str = ""
) -> ExportedVersion:
    """The version (0: current) that ``manager`` serves, as a standalone model."""
    fmt, target = fmt or "onnx", target or DEFAULT_TARGET
    if fmt not in FORMATS:
        raise InvalidInputError(f"unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
    if target not in TARGETS:
        raise InvalidInputError(f"unknown export target {target!r}; known: {', '.join(TARGETS)}")
    loaded = manager.serving(model_id, version)
    # the registry's record of that version: an erasure in another process may have rewritten it
    # a moment ago, before this process's watcher dropped what it holds
    record = manager.registry.get(model_id, loaded.version)
    calibration = json.dumps(record.extra.get("open_set") or None, sort_keys=True)
    key = (record.model_id, record.version, record.content_hash, calibration, target)
    with _lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    from hagil_service.learning.export.onnx_export import export_record

    data = export_record(manager.registry, record, target)
    out = ExportedVersion(
        record.model_id,
        record.version,
        fmt,
        target,
        data,
        "sha256:" + hashlib.sha256(data).hexdigest(),
        record.content_hash,
        tuple(record.class_names),
    )
    with _lock:
        _cache[key] = out
        while len(_cache) > CACHED:
            _cache.popitem(last=False)
    return out
