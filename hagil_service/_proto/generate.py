"""Regenerate the Python gRPC code from ``protos/`` (needs the ``dev`` extra: grpcio-tools).

    python -m hagil_service._proto.generate [--check]

The generated code is checked in so that the runtime does not need grpcio-tools. It lives in one
place, the small ``hagil_proto`` package (``clients/hagil_proto``), which the client distribution
(``clients/pyproject.toml``) and the service both ship, so the client installs without the service.
``hagil_service._proto.hagil.v1.<module>`` are thin modules that stand for the generated ones (the
very same module objects at run time, star imports for type checkers), written here too, so the
service's imports did not change. grpc_tools emits absolute imports (``from hagil.v1 import ...``)
that only work with the output folder on sys.path; we rewrite them to package imports instead of
touching sys.path at import time.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROTO_ROOT = ROOT / "protos"
OUT_ROOT = ROOT / "clients" / "hagil_proto"
PACKAGE = "hagil_proto"
# The service's own import path for the generated modules, kept as re-exports of PACKAGE's.
SHIM_ROOT = Path(__file__).resolve().parent
SHIM_PACKAGE = "hagil_service._proto"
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


def shim_text(rel: Path) -> str:
    """The re-export module ``SHIM_PACKAGE.<rel>`` for the generated ``PACKAGE.<rel>`` (.py or .pyi)."""
    if rel.name == "__init__.py":
        return ""
    module = ".".join(rel.with_suffix("").parts)
    source = f"{PACKAGE}.{module}"
    head = f'"""The generated ``{source}`` (see ``{SHIM_PACKAGE}.generate``)."""\n\n'
    if rel.suffix == ".pyi":
        return f"{head}from {source} import *  # noqa: F403\n"
    package, _, name = source.rpartition(".")
    return (
        f"{head}import sys as _sys\n\n"
        f"from {package} import {name} as _generated\n"
        f"from {source} import *  # noqa: F403\n\n"
        "# the same module object under both names: one descriptor pool entry, identical classes\n"
        "_sys.modules[__name__] = _generated\n"
    )


def write_shims(produced: list[Path]) -> list[Path]:
    written = []
    for rel in produced:
        path = SHIM_ROOT / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(shim_text(rel))
        written.append(path)
    return written


def stale_shims(produced: list[Path]) -> list[str]:
    return [
        str((SHIM_ROOT / rel).relative_to(ROOT))
        for rel in produced
        if not (SHIM_ROOT / rel).exists() or (SHIM_ROOT / rel).read_text() != shim_text(rel)
    ]


def _normalised(path: Path) -> str:
    return _STAMPS.sub("", path.read_text())


def stale_files() -> list[str]:
    """Generated files that differ from (or are missing in) the checked-in copy, and re-export
    modules of the service that are missing or not as ``shim_text`` writes them (paths from the root).

    Version stamps are ignored, so a newer grpcio-tools that emits the same code is not "stale".
    """
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp)
        stale = []
        produced = generate(fresh)
        for rel in produced:
            current = OUT_ROOT / rel
            if not current.exists() or _normalised(current) != _normalised(fresh / rel):
                stale.append(str(current.relative_to(ROOT)))
        return stale + stale_shims(produced)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="only report whether the checked-in code is stale"
    )
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files()
        for rel in stale:
            print(f"stale: {rel}", file=sys.stderr)
        return 1 if stale else 0
    produced = generate(OUT_ROOT)
    for done in produced:
        print(f"wrote {OUT_ROOT.relative_to(ROOT) / done}")
    for path in write_shims(produced):
        print(f"wrote {path.relative_to(ROOT)} (re-exports {PACKAGE})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
