"""Moved to ``hagil_landmarks.pool`` (shared with the stand-alone client): the same module."""

import sys as _sys

from hagil_landmarks import pool as _moved
from hagil_landmarks.pool import *  # noqa: F403

# the same module object under both names: identical classes, one set of module state
_sys.modules[__name__] = _moved
