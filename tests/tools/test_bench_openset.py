"""``hagil bench openset`` on real Massey hands: the issue's JSON keys, and the same-shape split."""

from __future__ import annotations

import json

import numpy as np
from cli_helpers import refused
from service_helpers import LANDMARKS, requires_landmarks

from hagil_service.cli.main import main
from hagil_service.learning.data import load_dataset
from hagil_tools.cli.bench_openset import _pairs, _twin_known


@requires_landmarks
def test_twin_known_marks_hands_whose_same_shape_partner_is_taught():
    data = load_dataset(LANDMARKS)
    names = list(data.class_names)
    labels = np.array([names.index(c) for c in ("0", "o", "2", "v", "a")])
    known = [names.index("o"), names.index("2")]  # o is known: a 0 is its twin; 2 known: a v is
    twins = _twin_known(data, labels, known, _pairs("0/o,2/v,6/w"))
    assert twins.tolist() == [True, False, False, True, False]


@requires_landmarks
def test_bench_openset_writes_the_issues_keys_and_the_same_shape_auroc(tmp_path, capsys):
    out, plain = tmp_path / "o.json", tmp_path / "p.json"
    common = ["bench", "openset", "--test-subjects", "3,4", "--runs", "2", "--one-class", "2"]
    assert main([*common, "--json", str(out)]) == 0
    assert main([*common, "--same-shape", "", "--json", str(plain)]) == 0
    res, res_plain = json.loads(out.read_text()), json.loads(plain.read_text())
    assert res["auroc"]["mean"] > res["msp_auroc"]["mean"] > 0.5  # the chosen score beats MSP here
    assert 0 <= res["fpr_at_95_tpr"]["mean"] < res["msp_fpr_at_95_tpr"]["mean"] <= 1
    assert res["known_accuracy"]["mean"] > 50
    assert {"auroc", "accepted", "rejected"} <= set(res["one_class"])
    assert 0 < res["known_accepted"]["mean"] <= 1 and 0 <= res["unknown_rejected"]["mean"] <= 1
    assert res["auroc"] == res_plain["auroc"]  # same seeded runs
    # With no pairs named, nothing is left out; with Massey's pairs, only twins of known classes are.
    assert res_plain["auroc_without_same_shape"] == res_plain["auroc"]
    assert res["auroc_without_same_shape"] != res["auroc"]


def test_bench_openset_refuses_settings_that_would_leave_nothing_to_measure(capsys):
    for argv, words in (
        (["--runs", "0"], "--runs: expected an integer >= 1"),
        (["--known-fraction", "1"], "--known-fraction: expected a share between 0 and 1"),
        (["--one-class", "-1"], "--one-class: expected an integer >= 0"),
        (["--same-shape", "0-o"], "--same-shape: expected pairs like 0/o"),
    ):
        assert words in refused(capsys, ["bench", "openset", *argv])
