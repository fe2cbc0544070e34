"""`hagil bench abuse`, short: every attack runs against a real server and is refused as it should."""

from __future__ import annotations

import argparse
import json

from hagil_tools.cli import bench_abuse


def test_short_abuse_run(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    bench_abuse.add_arguments(parser)
    out = tmp_path / "abuse.json"
    assert bench_abuse.run(parser.parse_args(["--duration", "4", "--json", str(out)])) == 0
    figures = json.loads(out.read_text())
    for key in ("peak_rss_mb", "honest_p99_ms", "honest_errors", "health_failures", "cpu_after_deadline_s"):
        assert isinstance(figures[key], int | float)
    assert figures["phantom_models"] == 0 and figures["ids_leaked"] == 0
    assert figures["amplification"]["codes"] == {"RESOURCE_EXHAUSTED": figures["amplification"]["calls"]}
    assert set(figures["idle_streams"]["codes"]) <= {"RESOURCE_EXHAUSTED", "DEADLINE_EXCEEDED"}
    assert figures["idle_streams"]["codes"]["RESOURCE_EXHAUSTED"] >= 1  # past the per-token cap
    assert figures["cancelled_streams"]["errors_logged"] == 0
    small = figures["small_ones"]
    assert small["newline_model_id"] == small["smoothing_window_2e32"] == "INVALID_ARGUMENT"
    assert small["zero_width_class_name"] == "INVALID_ARGUMENT"
    assert small["casefold_class_name"] == "ALREADY_EXISTS"
    assert small["garbage_without_token"] == "UNAUTHENTICATED"
    assert "peak_rss_mb" in capsys.readouterr().out
    # the serving attacks of issue 22
    assert figures["stuck_jobs"] == 0 and figures["lock_order"]["stuck_calls"] == 0
    assert "DEADLINE_EXCEEDED" not in figures["lock_order"]["codes"]
    assert figures["stream_frames"]["codes"] == {"RESOURCE_EXHAUSTED": 9}
    assert set(figures["near_limit_answers"]["codes"]) <= {"OK", "RESOURCE_EXHAUSTED"}
    flood = figures["silent_connections"]
    assert (
        flood["connections"] > flood["server_fd_limit"]
        and flood["server_fds_peak"] < flood["server_fd_limit"]
    )
    assert flood["teach_during_flood"] == flood["predict_during_flood"] == "OK"
    assert figures["huge_subject"]["code"] == "INVALID_ARGUMENT"
    assert figures["huge_subject"]["registry_growth_mb"] < 1
