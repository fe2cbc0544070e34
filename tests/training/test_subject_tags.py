"""Subject tags (issue 22, items 8 and 9): bounded like names, stored once per subject rather than
once per sample, read back from versions written before, and kept out of job reasons and logs."""

from __future__ import annotations

import io
import json
import logging

import grpc
import numpy as np
import pytest
from hardening_helpers import hands, running, settings

from hagil_client import NO_RETRY, HagilClient, InvalidArgumentError
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.learning.openset.calibration import holdout_subjects_from_bytes, holdout_to_bytes

PRECOMPUTED = {"backend": {"name": "precomputed"}}


def client_of(srv) -> HagilClient:
    return HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    config = settings(tmp_path_factory.mktemp("subjects"), model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        yield srv, client


def test_a_subject_tag_is_bounded_and_never_quoted_back(served):
    srv, client = served
    before = [(m.model_id, m.current_version) for m in srv.manager.registry.list_models()]
    for tag in ("p" * 129, "q" * (8 * 1024 * 1024)):
        with pytest.raises(InvalidArgumentError, match="subject tag has .* limit is 128") as err:
            client.add_class({"a": hands("a"), "b": hands("b")}, model_id="tagged", subject=tag)
        assert tag[:20] not in str(err.value)
    with pytest.raises(InvalidArgumentError, match="control"):
        client.add_class({"a": hands("a"), "b": hands("b")}, model_id="tagged", subject="bob\x00")
    client.add_class({"a": hands("a"), "b": hands("b")}, model_id="tagged", subject="b" * 128)  # the limit
    with pytest.raises(grpc.RpcError, match="subject tag has 129 characters"):
        client.stub.EraseSubject(pb.EraseSubjectRequest(model_id="tagged", subject="b" * 129), timeout=30)
    after = [(m.model_id, m.current_version) for m in srv.manager.registry.list_models()]
    assert after == sorted({*before, ("tagged", 1)})


def test_a_tag_is_stored_once_per_subject_not_once_per_sample(served):
    srv, client = served
    tag = "s" * 128
    sizes = {}
    for model, subject in (("plain", ""), ("one-person", tag)):
        client.add_class(
            {"a": hands("a", 100), "b": hands("b", 100)},
            model_id=model,
            subject=subject,
            holdout_fraction=0.4,
        )
        record = srv.manager.registry.get(model, 1)
        sizes[model] = {n: len(srv.manager.registry.read_artifact(record, n)) for n in record.artifacts}
    held_rows = 80  # 40 % of 200 samples
    per_row_before = held_rows * len(tag) * 4  # a numpy unicode array of one JSON string, per row
    extra = sizes["one-person"]["holdout"] - sizes["plain"]["holdout"]
    assert extra < 2500 < per_row_before, sizes
    assert sizes["one-person"]["learner"] - sizes["plain"]["learner"] < 4 * len(tag) * 2 + 4096, sizes


def test_held_out_tags_written_by_earlier_versions_are_still_read():
    rows = {"a": np.zeros((3, 21, 3), np.float32), "b": np.zeros((2, 21, 3), np.float32)}
    tags = {"a": ["bob", "", "alice"], "b": ["bob", "bob"]}
    buf = io.BytesIO()  # the format of versions written before tags were stored once
    np.savez(
        buf,
        names=np.array(json.dumps(["a", "b"])),
        c0=rows["a"],
        c1=rows["b"],
        subjects=np.array(json.dumps(tags)),
    )
    assert holdout_subjects_from_bytes(buf.getvalue()) == tags
    assert holdout_subjects_from_bytes(holdout_to_bytes(rows, tags)) == tags
    assert holdout_subjects_from_bytes(holdout_to_bytes(rows, {"b": ["x", "y"]})) == {"b": ["x", "y"]}
    assert holdout_subjects_from_bytes(holdout_to_bytes(rows)) == {}


def test_a_refused_erasure_keeps_the_tag_out_of_job_reasons_and_logs(served, caplog):
    srv, client = served
    client.add_class({"a": hands("a"), "b": hands("b")}, model_id="erase-me", subject="bobsecret")
    caplog.set_level(logging.INFO)
    with pytest.raises(grpc.RpcError) as err:  # every class would be left with no exemplar
        client.stub.EraseSubject(pb.EraseSubjectRequest(model_id="erase-me", subject="bobsecret"), timeout=60)
    assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    [job] = [j for j in client.list_jobs("erase-me") if j.operation == "erase"]
    assert job.state == "failed" and "<erased>" in job.reason and "bobsecret" not in job.reason
    assert "bobsecret" not in client.get_job(job.job_id, model_id="erase-me").reason
    assert not [r for r in caplog.records if "bobsecret" in r.getMessage()]
