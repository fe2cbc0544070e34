"""Entry points of a plugin group, read once per ``sys.path``.

``importlib.metadata.entry_points`` scans every installed distribution (about 11 ms here), and the
service asks for a strategy on every version it loads: a replica following another's commits, a
cache miss. Distributions only change with ``sys.path`` (or an install, after which the service is
restarted), so the answer is kept per path.
"""

from __future__ import annotations

import sys
import threading
from importlib.metadata import EntryPoint, entry_points

_cache: dict[tuple[str, tuple[str, ...]], tuple[EntryPoint, ...]] = {}
_lock = threading.Lock()


def group_entry_points(group: str) -> tuple[EntryPoint, ...]:
    key = (group, tuple(sys.path))
    with _lock:
        hit = _cache.get(key)
    if hit is None:
        hit = tuple(entry_points(group=group))
        with _lock:
            if len(_cache) > 64:  # sys.path changed many times (tests): start over
                _cache.clear()
            _cache[key] = hit
    return hit
