"""`hagil bench load`, short: 8 clients for 5 s while AddClass jobs train; no unexpected errors."""

from __future__ import annotations

import argparse
import json
import math

from hagil_tools.cli import bench_load


def args_for(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_load.add_arguments(parser)
    args = parser.parse_args([])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def test_short_load_run(tmp_path, capsys):
    out = tmp_path / "load.json"
    args = args_for(clients=8, duration=5.0, processes=2, isolation="thread", epochs=5, json=out)
    assert bench_load.run(args) == 0
    figures = json.loads(out.read_text())
    assert figures["errors"] == {}  # only the intended RESOURCE_EXHAUSTED of a full queue
    assert figures["predict_calls"] > 50 and figures["stream_frames"] > 50
    assert figures["requests"] >= figures["predict_calls"] + figures["stream_frames"]
    assert figures["add_class_committed"] >= 1 and figures["wrong_labels"] == 0
    assert 0 < figures["p50_ms"] <= figures["p99_ms"] and math.isfinite(figures["p99_ms"])
    assert isinstance(figures["rss_growth_mb"], float)
    assert "p99_ms" in capsys.readouterr().out


def test_target_must_be_loopback(capsys):
    assert bench_load.run(args_for(target="10.1.2.3:50051")) == 2
    assert "must be a loopback address" in capsys.readouterr().err
    assert bench_load.run(args_for(target="no-port")) == 2
