"""Regenerate the Python gRPC code from ``protos/`` (needs the ``dev`` extra: grpcio-tools).

    python -m hagil_service._proto.generate [--check]

The generated code is checked in so that the runtime does not need grpcio-tools. grpc_tools emits
absolute imports (``from hagil.v1 import ...``) that only work with the output folder on sys.path;
we rewrite them to package imports instead of touching sys.path at import time.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROTO_ROOT = ROOT / "protos"
OUT_ROOT = Path(__file__).resolve().parent
PACKAGE = "hagil_service._proto"
_IMPORT = re.compile(r"^(from|import) hagil\.v1", re.MULTILINE)
# Lines that only record which grpcio-tools / protobuf produced the file.
_STAMPS = re.compile(r"^(GRPC_GENERATED_VERSION = .*|# Protobuf Python Version: .*|    \d+,)$", re.MULTILINE)


def proto_files() -> list[Path]:
    return sorted(PROTO_ROOT.glob("hagil/**/*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Run protoc into ``out_dir``; return the generated files (relative paths)."""
    import grpc_tools
    from grpc_tools import protoc

    include = Path(grpc_tools.__file__).parent / "_proto"
    files = [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    args = [
        "grpc_tools.protoc",
        f"-I{PROTO_ROOT}",
        f"-I{include}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        *files,
    ]
    if protoc.main(args) != 0:
        raise RuntimeError("protoc failed")
    produced = []
    for path in sorted((out_dir / "hagil").rglob("*.py*")):
        if path.suffix not in (".py", ".pyi"):
            continue
        text = _IMPORT.sub(lambda m: f"{m.group(1)} {PACKAGE}.hagil.v1", path.read_text())
        path.write_text(text)
        produced.append(path.relative_to(out_dir))
    for pkg in {p.parent for p in produced}:
        init = out_dir / pkg / "__init__.py"
        if not init.exists():
            init.write_text("")
            produced.append(init.relative_to(out_dir))
        parent = pkg.parent
        while parent != Path("."):
            (out_dir / parent / "__init__.py").touch()
            if parent / "__init__.py" not in produced:
                produced.append(parent / "__init__.py")
            parent = parent.parent
    return sorted(set(produced))


def _normalised(path: Path) -> str:
    return _STAMPS.sub("", path.read_text())


def stale_files() -> list[str]:
    """Generated files that differ from (or are missing in) the checked-in copy.

    Version stamps are ignored, so a newer grpcio-tools that emits the same code is not "stale".
    """
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp)
        stale = []
        for rel in generate(fresh):
            current = OUT_ROOT / rel
            if not current.exists() or _normalised(current) != _normalised(fresh / rel):
                stale.append(str(rel))
        return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="only report whether the checked-in code is stale"
    )
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files()
        for rel in stale:
            print(f"stale: {PACKAGE.replace('.', '/')}/{rel}", file=sys.stderr)
        return 1 if stale else 0
    for rel in generate(OUT_ROOT):
        print(f"wrote {OUT_ROOT.relative_to(ROOT) / rel}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
