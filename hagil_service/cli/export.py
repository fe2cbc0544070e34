"""`hagil export`: one committed model version as a standalone ONNX model (no server needed to run it).

Reads the registry on disk, like `hagil registry` (same config and data dir); the output runs in
onnxruntime from Python, C++ or any other language that has it. See README "Run a model without
the server".
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    from hagil_service.learning.export.targets import DEFAULT_TARGET, TARGETS

    p = subparsers.add_parser("export", help="write a model version as an ONNX model (landmarks -> scores)")
    p.add_argument("--config", type=Path, help="YAML or TOML config (default: $HAGIL_CONFIG)")
    p.add_argument("--data-dir", type=Path, help="registry directory (config: storage.data_dir)")
    p.add_argument("--model", required=True, help="model id")
    p.add_argument("--version", type=int, default=0, help="version number (default: the current one)")
    p.add_argument("--format", choices=["onnx"], default="onnx", help="output format")
    p.add_argument("--out", type=Path, required=True, help="file to write, e.g. model.onnx")
    p.add_argument(
        "--target",
        choices=sorted(TARGETS),
        default=DEFAULT_TARGET,
        help="; ".join(f"{t.name}: {t.description}" for t in TARGETS.values()),
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hagil_service.config import load_settings
    from hagil_service.learning.export.onnx_export import export_version, read_metadata
    from hagil_service.registry import ModelRegistry

    settings = load_settings(args.config, storage={"data_dir": args.data_dir})
    registry = ModelRegistry.open(settings.storage.data_dir)
    try:
        data, record = export_version(registry, args.model, args.version or None, args.target)
    finally:
        registry.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(args.out)
    meta = read_metadata(data)
    names = meta["class_names"]
    shown = ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")
    print(
        f"wrote {args.out}: model {record.model_id!r} version {record.version} ({record.strategy}, "
        f"{len(names)} classes: {shown}), target {args.target}, {len(data) / 1024:.0f} KiB, "
        f"sha256:{hashlib.sha256(data).hexdigest()}"
    )
    print("  input  landmarks  N x 21 x 3 float32 (MediaPipe image-normalised x, y, z)")
    print(f"  output scores     N x {len(names)} float32 (rows sum to 1)")
    print("  output labels     N int64 (index into the metadata's hagil.class_names)")
    threshold = meta.get("unknown_threshold", "none calibrated")
    print(f"  output knownness  N float32 ({meta['knownness_kind']}; unknown below {threshold})")
    return 0
