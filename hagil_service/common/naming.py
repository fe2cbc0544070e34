"""Class names a person can tell apart: the one check every path that names a class goes through.

Names end up in logs, tables, file names and on screens, where ``é`` (NFC) and ``e`` + U+0301 (NFD)
look the same, ``f`` and ``f`` + ZERO WIDTH SPACE look the same, and an RTL override reverses what
follows it. So a name is normalised to NFC, refused when it holds a control, format (Cf: zero-width,
bidi controls), surrogate, private-use, unassigned, separator or other invisible character, and
refused when it equals an existing name after case-folding (``Stop`` beside ``stop``) unless the
config allows that. AddClass uses it; rename and merge reuse it. No torch, no grpc.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable

from hagil_service.common.errors import AlreadyExistsError, InvalidInputError

MAX_CLASS_NAME = 128

# Categories never allowed: control, format (bidi controls, zero-width), surrogate, private use,
# unassigned, line / paragraph separators.
_REFUSED_CATEGORIES = {"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"}
# Invisible or blank characters of other categories (fillers, blank patterns, joiners, selectors).
_INVISIBLE = {
    0x034F,  # COMBINING GRAPHEME JOINER
    0x115F,
    0x1160,
    0x3164,
    0xFFA0,  # Hangul fillers
    0x2800,  # BRAILLE PATTERN BLANK
    0x17B4,
    0x17B5,  # Khmer inherent vowels
    0x180B,
    0x180C,
    0x180D,
    0x180F,  # Mongolian variation selectors
    *range(0xFE00, 0xFE10),  # variation selectors
    *range(0xE0100, 0xE01F0),  # variation selectors supplement
}


def fold_class_name(name: str) -> str:
    """The key two names collide on: compatibility-normalised, then case-folded."""
    return unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name).casefold())


def _problem(ch: str) -> str | None:
    cp = ord(ch)
    category = unicodedata.category(ch)
    if category in ("Cc",):
        return "control characters"
    if category in _REFUSED_CATEGORIES or cp in _INVISIBLE:
        return "invisible or bidi-control characters"
    if category == "Zs" and ch != " ":
        return "a space other than U+0020"
    return None


def validate_class_name(
    name: str,
    existing: Iterable[str] = (),
    *,
    allow_casefold_duplicates: bool = False,
    max_chars: int = MAX_CLASS_NAME,
) -> str:
    """``name`` in NFC, checked; raises InvalidInputError (bad name) or AlreadyExistsError.

    ``existing`` are the names it must differ from (the model's classes, the request's other
    classes): an exact match, or, unless ``allow_casefold_duplicates``, a case-folded one, refuses.
    """
    if not isinstance(name, str):
        raise InvalidInputError(f"class name must be text, got {type(name).__name__}")
    nfc = unicodedata.normalize("NFC", name)
    if not nfc or not nfc.strip() or nfc != nfc.strip() or len(nfc) > max_chars:
        raise InvalidInputError(
            f"class names must be 1-{max_chars} characters without surrounding spaces, got {name!r}"
        )
    for i, ch in enumerate(nfc):
        problem = _problem(ch)
        if problem is not None:
            raise InvalidInputError(
                f"class name {name!r} contains {problem} (U+{ord(ch):04X} at position {i}); "
                "names must look like what they are"
            )
    folded = fold_class_name(nfc)
    for other in existing:
        if other == nfc:
            raise AlreadyExistsError(f"class {nfc!r} already exists")
        if not allow_casefold_duplicates and fold_class_name(other) == folded:
            raise AlreadyExistsError(
                f"class {nfc!r} looks the same as the existing class {other!r} (they differ only in "
                "case or Unicode form); pick another name, or set limits.allow_casefold_duplicate_classes"
            )
    return nfc


def validate_class_names(
    names: Iterable[str], existing: Iterable[str] = (), *, allow_casefold_duplicates: bool = False
) -> list[str]:
    """validate_class_name for each of ``names``, against ``existing`` and against each other."""
    known = list(existing)
    out: list[str] = []
    for name in names:
        try:
            nfc = validate_class_name(name, out, allow_casefold_duplicates=allow_casefold_duplicates)
        except AlreadyExistsError as exc:
            raise InvalidInputError(f"class {name!r} appears twice in the request ({exc})") from None
        nfc = validate_class_name(nfc, known, allow_casefold_duplicates=allow_casefold_duplicates)
        out.append(nfc)
    return out
