"""The argument parser of the `hagil` and `hagil-client` commands: argparse with three rules changed.

- No abbreviated long flags (``allow_abbrev=False``): ``--token abc`` must not silently become
  ``--token-file abc``.
- A negative number is a value, also in scientific notation: ``--unknown-threshold -1.21e+03``
  (pasted from ``hagil client versions``) works like ``--unknown-threshold=-1.21e+03``.
- A mistake prints one line, what was wrong and where to read more (``see `PROG --help```), not the
  usage block; an unknown flag close to a known one says which one was probably meant.

Subparsers inherit the class (argparse makes them with ``parser_class=type(parent)``).
"""

from __future__ import annotations

import argparse
import difflib
import re
from collections.abc import Sequence
from typing import Any, NoReturn

NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^-inf(?:inity)?$", re.IGNORECASE)


class HagilArgumentParser(argparse.ArgumentParser):
    HINTS = {"--token": "a token is never an argument: set $HAGIL_TOKEN, or name a file with --token-file"}
    """Unknown flags users type often, and what to do instead."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")

    def unrecognized(self, unknown: Sequence[str]) -> NoReturn:
        """Refuse arguments no parser took, naming the closest known flag of this command."""
        known = [s for a in self._actions for s in a.option_strings if s.startswith("--")]
        flags = [u.split("=", 1)[0] for u in unknown if u.startswith("--")]
        near = [m for f in flags for m in difflib.get_close_matches(f, known, n=1, cutoff=0.75)]
        hints = [self.HINTS[f] for f in flags if f in self.HINTS]
        hint = f" ({hints[0]})" if hints else f" (did you mean {near[0]}?)" if near else ""
        self.error(f"unrecognized arguments: {' '.join(unknown)}{hint}")
