"""Moved to ``hagil_landmarks.types`` (shared with the stand-alone client): the same module."""

import sys as _sys

from hagil_landmarks import types as _moved
from hagil_landmarks.types import *  # noqa: F403

# the same module object under both names: identical classes, one set of module state
_sys.modules[__name__] = _moved
