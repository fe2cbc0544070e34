"""Keep the native libraries' chatter (MediaPipe, LiteRT, XNNPACK, absl) out of the terminal.

MediaPipe's C++ code writes about 15 lines per landmarker to file descriptor 2 when it is created,
on its first image and when it closes ("INFO: Created TensorFlow Lite XNNPACK delegate", "W0000 ...
inference_runner_litert.cc ..."), in every process that runs one. No environment variable reaches
all of them (absl logs before InitGoogle ignore GLOG_*), so ``filter_native_logs`` puts a pipe on
fd 2: Python keeps writing to the real stderr through a duplicate, and a thread copies what native
code writes through the pipe, dropping its INFO and WARNING lines and keeping its errors. Worker
processes inherit the pipe, so they are filtered too. ``hagil --verbose`` (or HAGIL_NATIVE_LOGS=1)
leaves fd 2 alone.

gRPC's core logs its own errors to fd 2 as well (``E1221 ... add_port.cc:83] Failed to add port``,
beside the Python exception that says the same): ``quiet_native_libraries`` sets GRPC_VERBOSITY=NONE
before grpc is imported, unless ``--verbose`` or ``--log-level DEBUG`` asks for native output (a
GRPC_VERBOSITY or GRPC_TRACE the user set is kept).
"""

from __future__ import annotations

import os
import re
import sys
import threading
from collections.abc import Sequence

# INFO: / WARNING: lines of LiteRT and TFLite; absl/glog I and W lines ("W0000 00:00:1797432775.000855
# 23998 inference_runner_litert.cc:1433] ..."); E (error) and F (fatal) lines pass
NOISE = re.compile(rb"^(INFO: |WARNING: |[IW]\d{4} [\d:.]+ +\d+ [\w.-]+:\d+\])")
ENV_VERBOSE = "HAGIL_NATIVE_LOGS"

_installed = False


def _copy(read_fd: int, out_fd: int) -> None:
    with os.fdopen(read_fd, "rb", buffering=0) as pipe:
        pending = b""
        while chunk := pipe.read(65536):
            *lines, pending = (pending + chunk).split(b"\n")
            kept = b"".join(line + b"\n" for line in lines if not NOISE.match(line))
            if kept:
                os.write(out_fd, kept)
        if pending and not NOISE.match(pending):
            os.write(out_fd, pending)


def wants_native_logs(argv: Sequence[str]) -> bool:
    """``--verbose``, ``--log-level DEBUG`` (or HAGIL_LOG_LEVEL=DEBUG, HAGIL_NATIVE_LOGS=1) in ``argv``."""
    if os.environ.get(ENV_VERBOSE, "") not in ("", "0") or "--verbose" in argv:
        return True
    levels = [os.environ.get("HAGIL_LOG_LEVEL", "")]
    for i, arg in enumerate(argv):
        if arg == "--log-level" and i + 1 < len(argv):
            levels.append(argv[i + 1])
        elif arg.startswith("--log-level="):
            levels.append(arg.split("=", 1)[1])
    return "DEBUG" in (level.strip().upper() for level in levels)


def quiet_native_libraries() -> None:
    """Before grpc is imported: no native gRPC log lines (its errors reach the caller as exceptions)."""
    if not os.environ.get("GRPC_TRACE"):
        os.environ.setdefault("GRPC_VERBOSITY", "NONE")


def filter_native_logs() -> bool:
    """Filter fd 2 for the rest of the process (once); False when verbose or already filtered."""
    global _installed
    if _installed or os.environ.get(ENV_VERBOSE, "") not in ("", "0"):
        return False
    try:
        sys.stderr.flush()
        real = os.dup(2)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 2)
        os.close(write_fd)
    except OSError:  # no fd 2 (daemonised), nothing to filter
        return False
    os.set_inheritable(2, True)
    encoding = getattr(sys.stderr, "encoding", None) or "utf-8"
    sys.stderr = os.fdopen(
        real, "w", buffering=1, encoding=encoding, errors="backslashreplace", closefd=False
    )
    threading.Thread(target=_copy, args=(read_fd, real), name="native-log-filter", daemon=True).start()
    _installed = True
    return True
