"""Whether a TCP port is taken, and by which process: so `hagil serve` says "port 50051 is taken by
pid 4242 (hagil serve)" and names the flag that picks another, instead of gRPC's native bind error.

The owner is read from ``/proc/net/tcp{,6}`` (the listening socket's inode) and ``/proc/*/fd`` (which
process holds that inode): Linux only, and only for processes this user may inspect; elsewhere the
message just says the port is taken.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

LISTEN = "0A"  # TCP state in /proc/net/tcp


def port_in_use(host: str, port: int) -> bool:
    """True when some address ``host`` names already has a listener on ``port``."""
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror:
        return False  # not ours to judge: the bind reports it
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: TIME_WAIT is free
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    return True
    return False


def _listening_inodes(port: int) -> set[str]:
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[3] == LISTEN and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(fields[9])
    return inodes


def port_owner(port: int) -> str | None:
    """``pid N (command line)`` of the process listening on ``port``, when it can be found."""
    inodes = {f"socket:[{i}]" for i in _listening_inodes(port)}
    if not inodes:
        return None
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (proc / "fd").iterdir()):
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                return f"pid {proc.name} ({_short(cmd)})"
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return None


def _short(cmd: str, limit: int = 80) -> str:
    parts = cmd.split()
    if parts and "python" in Path(parts[0]).name and len(parts) > 1:  # python .../hagil serve -> hagil serve
        parts = parts[1:]
    if parts:
        parts[0] = Path(parts[0]).name
    text = " ".join(parts)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def port_taken_message(host: str, port: int, flag: str, config_key: str) -> str:
    """One line: which port is taken, by what if it can be found, and how to pick another."""
    owner = port_owner(port)
    by = f" by {owner}" if owner else " by another process"
    return (
        f"port {port} on {host} is already taken{by}; stop it, or pick another port with {flag} N "
        f"(config: {config_key}; {flag} 0 picks any free one)"
    )
