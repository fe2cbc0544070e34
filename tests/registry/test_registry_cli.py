"""`hagil registry list|show|export|import|gc` on a data directory and on a PostgreSQL registry."""

from __future__ import annotations

import json

import pytest
from postgres_cluster import needs_postgres

from hagil_service.cli.main import main
from hagil_service.registry import ModelRegistry, VersionMeta


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def base(request, tmp_path) -> tuple[str, ...]:
    """`hagil registry` and the option that names a registry holding three versions of "arm"."""
    if request.param == "sqlite":
        reg = ModelRegistry.open(tmp_path / "data")
        where = ("--data-dir", str(tmp_path / "data"))
    else:
        url = request.getfixturevalue("postgres_url")
        reg = ModelRegistry.connect(url)
        where = ("--url", url)
    for i, classes in enumerate((["a", "b"], ["a", "b", "c"], ["a", "b", "c", "d"])):
        reg.commit("arm", VersionMeta(class_names=classes, new_classes=classes[-1:]), {"learner": b"w%d" % i})
    reg.close()
    return ("registry", *where)


def run(capsys, *argv: str) -> str:
    assert main(list(argv)) == 0
    return capsys.readouterr().out


def test_list_show_export_import_gc(base, tmp_path, capsys):
    models = json.loads(run(capsys, *base, "list", "--json"))["models"]
    assert [(m["model_id"], m["current_version"], m["num_versions"]) for m in models] == [("arm", 3, 3)]
    versions = json.loads(run(capsys, *base, "list", "arm", "--json"))["versions"]
    assert [v["version"] for v in versions] == [1, 2, 3]
    assert "* 3: +d, 4 classes" in run(capsys, *base, "list", "arm")
    assert json.loads(run(capsys, *base, "show", "arm", "2"))["class_names"] == ["a", "b", "c"]

    out = tmp_path / "arm-v2.zip"
    assert "exported arm version 2" in run(capsys, *base, "export", "arm", "--version", "2", "-o", str(out))
    assert "imported as copy version 1" in run(capsys, *base, "import", str(out), "--model", "copy")
    assert json.loads(run(capsys, *base, "show", "copy"))["kind"] == "import"

    report = json.loads(run(capsys, *base, "gc", "--keep-last", "1", "--orphan-grace", "0", "--json"))
    assert sorted((d["model_id"], d["version"]) for d in report["deleted_versions"]) == [
        ("arm", 1),
        ("arm", 2),
    ]
    assert report["deleted_files"] == 1  # w1 lives on in "copy", w0 goes
    assert [v["version"] for v in json.loads(run(capsys, *base, "list", "arm", "--json"))["versions"]] == [3]


def test_errors_are_reported_not_raised(base, capsys):
    assert main([*base, "show", "ghost"]) == 2
    assert "model 'ghost' does not exist" in capsys.readouterr().err
