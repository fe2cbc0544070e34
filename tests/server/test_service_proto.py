"""The checked-in generated code matches protos/ (run `python -m hagil_service._proto.generate`)."""

from __future__ import annotations

from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

grpc_tools = pytest.importorskip("grpc_tools", reason="grpcio-tools is in the dev extra")


def _drop_json_names(message: descriptor_pb2.DescriptorProto) -> None:
    for field in message.field:
        field.ClearField("json_name")
    for nested in message.nested_type:
        _drop_json_names(nested)


def test_generated_code_is_current():
    from hagil_service._proto.generate import stale_files

    assert stale_files() == [], "regenerate: python -m hagil_service._proto.generate"


def test_descriptor_matches_a_fresh_compile(tmp_path):
    from grpc_tools import protoc

    from hagil_service._proto.generate import PROTO_ROOT, proto_files

    out = tmp_path / "set.pb"
    include = Path(grpc_tools.__file__).parent / "_proto"
    files = [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    assert (
        protoc.main(["protoc", f"-I{PROTO_ROOT}", f"-I{include}", f"--descriptor_set_out={out}", *files]) == 0
    )
    fresh = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    checked_in = descriptor_pb2.FileDescriptorProto.FromString(pb.DESCRIPTOR.serialized_pb)
    for d in (fresh, checked_in):  # json_name is derived data that protoc may or may not spell out
        for message in d.message_type:
            _drop_json_names(message)
    assert checked_in == fresh
    assert [m.name for m in pb.DESCRIPTOR.services_by_name["GestureService"].methods] == [
        "Predict",
        "StreamPredict",
        "AddClass",
        "Evaluate",
        "ListModels",
        "ListVersions",
        "GetVersion",
        "Rollback",
        "ListClasses",
        "UpdateClass",
        "RemoveClass",
        "RenameClass",
        "MergeClasses",
        "EraseSubject",
        "ExportVersion",
        "GetJob",
        "ListJobs",
        "DeleteModel",
        "DetectHands",
        "ListExemplars",
    ]
