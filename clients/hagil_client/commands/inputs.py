"""What the client commands read from disk, and the argument types that reject bad values early.

A mistake of the user (a missing path, a folder where a file belongs, a pattern that matches
nothing) raises ``UsageError``: the CLI prints its one line and exits 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp")


class UsageError(Exception):
    """The command line asks for something that cannot be done; the message says what and why."""


# ----- argument types (argparse turns their ArgumentTypeError into a usage line, exit 2) ----------
def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected a number >= {low}, got {value}")
    return value


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0)


def positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def fraction(text: str) -> float:
    value = positive_float(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"expected a share between 0 and 1, got {text}")
    return value


def existing_file(text: str) -> Path:
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return path


def existing_folder(text: str) -> Path:
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"no such folder: {text}")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    return path


# ----- image folders and landmark files -----------------------------------------------------------
def image_files(folder: Path, limit: int | None = None, pattern: str | None = None) -> list[Path]:
    """Image files of ``folder`` in name order, only those matching ``pattern`` (a glob) when given."""
    if not folder.is_dir():
        raise UsageError(f"not a folder: {folder}")
    files = sorted(
        p
        for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and (pattern is None or p.match(pattern))
    )
    return files[:limit] if limit else files


def has_class_folders(root: Path) -> bool:
    """Whether ``root`` is a ROOT of class folders (a sub-folder holds images) rather than one class."""
    return root.is_dir() and any(p.is_dir() and image_files(p) for p in root.iterdir())


def class_folders(
    root: Path, names: Sequence[str] | None = None, pattern: str | None = None
) -> dict[str, Path]:
    """Sub-folders of ``root`` that hold images (matching ``pattern``), by class name."""
    if not root.is_dir():
        raise UsageError(f"not a folder: {root}")
    folders = {p.name: p for p in sorted(root.iterdir()) if p.is_dir() and image_files(p)}
    wanted = list(names) if names else list(folders)
    missing = [n for n in wanted if n not in folders]
    if missing:
        raise UsageError(f"{root} has no folder of images named {', '.join(missing)}")
    unmatched = [n for n in wanted if not image_files(folders[n], pattern=pattern)]
    if unmatched and (names or len(unmatched) == len(wanted)):
        where = ", ".join(str(folders[n]) for n in unmatched)
        raise UsageError(f"--glob {pattern!r} matches no image in {where}")
    if not wanted:
        raise UsageError(f"{root} has no sub-folders of images (one per class)")
    return {n: folders[n] for n in wanted if n not in unmatched}


def npz_classes(
    path: Path, names: Sequence[str] | None = None, limit: int | None = None
) -> dict[str, np.ndarray]:
    """{class: landmarks} from a dataset .npz (landmarks, labels, class_names) or a one-class .npz."""
    import zipfile

    if not zipfile.is_zipfile(path):
        raise UsageError(f"{path} is not a .npz file (arrays saved with numpy.savez)")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot read {path} as a .npz: {exc}") from None
    with z:
        if "landmarks" not in z.files:
            raise UsageError(f"{path}: no 'landmarks' array")
        lm = z["landmarks"]
        if "labels" in z.files and "class_names" in z.files:
            labels, class_names = z["labels"], [str(c) for c in z["class_names"]]
            wanted = list(names) if names else [c for i, c in enumerate(class_names) if (labels == i).any()]
            missing = [n for n in wanted if n not in class_names]
            if missing:
                raise UsageError(
                    f"{path} has no class {', '.join(missing)} (it has {', '.join(class_names)})"
                )
            out = {n: lm[labels == class_names.index(n)] for n in wanted}
        else:
            if not names or len(names) != 1:
                raise UsageError(f"{path} has no labels: name its one class with --name")
            out = {names[0]: lm}
    return {n: a[:limit] if limit else a for n, a in out.items()}
