"""A free loopback port for a server that must keep its address (a restarted replica, a config file).

Binding port 0 picks from the kernel's ephemeral range, the range outgoing connections take their
source ports from: between picking a port that way and the server binding it, any client socket on
the machine may take it ("Address already in use", as CI once saw). Ports below the ephemeral range
are never handed out as source ports, so one that is free now stays free unless someone binds it.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
LOWEST = 10000  # below: the well-known and registered services people run


def _ephemeral_low() -> int | None:
    try:
        return int(RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def free_port(host: str = "127.0.0.1", tries: int = 200) -> int:
    """A port on ``host`` that nothing listens on, outside the ephemeral range when it can be read."""
    low = _ephemeral_low()
    if low is not None and low - LOWEST > 100:
        for port in random.sample(range(LOWEST, low), min(tries, low - LOWEST)):
            with socket.socket() as s:
                try:
                    s.bind((host, port))
                except OSError:
                    continue
                return port
    with socket.socket() as s:  # no /proc (not Linux) or a crowded range: the kernel's pick
        s.bind((host, 0))
        return int(s.getsockname()[1])
