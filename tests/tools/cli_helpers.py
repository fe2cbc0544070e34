"""The `hagil` command called in this process, for the tests of the tools' commands."""

from __future__ import annotations

from typing import Any

import pytest

from hagil_service.cli.main import main


def refused(capsys: Any, argv: list[str]) -> str:
    """What ``hagil *argv`` said on stderr when it refused its arguments (exit 2, as argparse does)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return str(capsys.readouterr().err)
