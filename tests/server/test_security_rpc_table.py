"""docs/SECURITY.md's table of RPCs and roles is the proto's method list and auth.py's rules."""

from __future__ import annotations

import re
from pathlib import Path

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.server.security.auth import RULES, SERVICE

DOC = Path(__file__).resolve().parents[2] / "docs" / "SECURITY.md"
# Rows for RPCs another branch adds (the cli helper's DeleteModel); the lead empties this at merge.
PENDING = {"DeleteModel"}


def _table() -> dict[str, str]:
    text = DOC.read_text()
    block = text.split("<!-- rpc-roles:begin -->", 1)[1].split("<!-- rpc-roles:end -->", 1)[0]
    rows = {}
    for line in block.splitlines():
        m = re.match(r"\| (\w+) \| `(\w+)` \|", line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} is listed twice"
            rows[m.group(1)] = m.group(2)
    return rows


def test_the_security_table_lists_every_rpc_of_the_proto_with_the_role_the_server_enforces():
    methods = {m.name for m in pb.DESCRIPTOR.services_by_name["GestureService"].methods}
    table = _table()
    missing = methods - set(table)
    assert not missing, f"docs/SECURITY.md lacks rows for {sorted(missing)}"
    extra = set(table) - methods - PENDING
    assert not extra, f"docs/SECURITY.md lists RPCs the proto does not have: {sorted(extra)}"
    for name in methods:
        rule = RULES.get(SERVICE + name)
        assert rule is not None, f"{name} has no rule in security/auth.py"
        assert table[name] == rule.role, f"{name}: the doc says {table[name]}, the server needs {rule.role}"
