"""`hagil client` as a new user meets it: every subcommand with bad arguments answers with one line,
no traceback, exit 2 for a mistake on the command line and 1 (with the gRPC status code) for an
error of the server; a refused connection says to start `hagil serve` or check --target."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hardening_helpers import epochs, running, settings
from service_helpers import landmarks, photo_tree, photos, requires_landmarks, requires_photos

from hagil_client.cli import user_words
from hagil_client.commands.inputs import UsageError, class_folders
from hagil_service.cli.main import main
from hagil_tools.bench.ports import free_port

pytestmark = [requires_photos, requires_landmarks]
CLASSES = ("a", "b", "l")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("cli")
    from hagil_client import HagilClient

    with running(settings(root, model_defaults=epochs(10, 5))) as srv:
        with HagilClient(f"127.0.0.1:{srv.port}") as client:
            client.add_class({c: landmarks(c) for c in CLASSES})
        yield f"127.0.0.1:{srv.port}", root


@pytest.fixture(scope="module")
def files(server, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("inputs")
    lm = np.concatenate([landmarks(c, limit=8) for c in ("y", "i")])
    labels = np.repeat([0, 1], 8)
    np.savez(root / "yi.npz", landmarks=lm, labels=labels, class_names=np.array(["y", "i"]))
    (root / "notes.txt").write_text("not an image\n")
    tree = photo_tree(root / "tree", ["a", "b"], (5,), 2)
    return {
        "npz": root / "yi.npz",
        "text": root / "notes.txt",
        "tree": tree,
        "photo": photos("a", (5,), 1)[0],
        "missing": root / "no-such-file.jpg",
    }


def hagil(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Exit code, stdout, stderr of `hagil ARGV` in this process; an escaping exception fails the test."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line(err: str, marker: str, *words: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if marker in ln]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# (subcommand and arguments, exit code, what the one line says); {x} are filled from `files`
MISTAKES = [
    (["predict", "--image", "{missing}"], 2, ["--image", "no such file"]),
    (["predict", "--image", "{tree}"], 2, ["is a folder"]),
    (["predict", "--image", "{photo}", "--version", "-1"], 2, ["--version", ">= 0"]),
    (["predict"], 2, ["--image", "--landmarks"]),
    (["predict", "--landmarks", "{text}"], 2, ["is not a .npz file"]),
    (["models", "--timeout", "-1"], 2, ["--timeout", "> 0"]),
    (["predict", "--image", "{photo}", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
    (["add-class", "--images", "{missing}", "--name", "x"], 2, ["no such folder"]),
    (["add-class", "--images", "{photo}", "--name", "x"], 2, ["is a file, not a folder"]),
    (["add-class", "--images", "{tree}", "--name", "a", "--glob", "zz*"], 2, ["'zz*'", "tree/a"]),
    (["add-class", "--images", "{tree}", "--name", "q"], 2, ["no folder of images named q"]),
    (["add-class", "--landmarks", "{npz}", "--holdout", "2"], 2, ["--holdout"]),
    (["add-class", "--landmarks", "{npz}", "--model", "defualt"], 2, ["'defualt'", "--create", "default"]),
    (["add-class", "--landmarks", "{npz}", "--limit", "0"], 2, ["--limit"]),
    (["evaluate", "--images", "{missing}"], 2, ["no such folder"]),
    (["evaluate", "--landmarks", "{npz}", "--version", "-3"], 2, ["--version"]),
    (["teach", "--name", "x", "--video", "{missing}"], 2, ["no such file"]),
    (["teach", "--name", "x", "--video", "{text}"], 2, ["cannot open", "as a video"]),
    (["teach", "--name", "x"], 2, ["--camera", "--video"]),
    (["teach", "--name", "x", "--video", "{photo}", "--every", "0"], 2, ["--every"]),
    (["show", "--version", "-1"], 2, ["--version"]),
    (["classes", "--version", "x"], 2, ["--version"]),
    (["rollback"], 2, ["--version"]),
    (["rollback", "--version", "-1"], 2, ["--version", ">= 1"]),
    (["versions", "--bogus"], 2, ["unrecognized arguments"]),
    (["add-class", "--landmarks", "{npz}", "--max-forgetting", "x"], 2, ["--max-forgetting", "number"]),
    (["add-class", "--landmarks", "{npz}", "--max-forgetting", "-1"], 2, ["--max-forgetting", ">= 0"]),
    (
        ["add-class", "--landmarks", "{npz}", "--forgetting-rule", "worst"],
        2,
        ["--forgetting-rule", "'class'"],
    ),
    (["update-class", "a", "--landmarks", "{npz}", "--forgetting-rule", "x"], 2, ["--forgetting-rule"]),
    (["update-class", "a"], 2, ["--images", "--landmarks"]),
    (["update-class", "a", "--images", "{missing}"], 2, ["no such folder"]),
    (["update-class", "a", "--landmarks", "{npz}", "--holdout", "2"], 2, ["--holdout"]),
    (["update-class", "a", "--landmarks", "{npz}", "--max-forgetting", "nan"], 2, ["--max-forgetting"]),
    (["update-class", "a", "--landmarks", "{npz}"], 2, ["has no class a", "it has y, i"]),
    (["update-class", "a", "--images", "{tree}", "--glob", "zz*"], 2, ["'zz*'", "tree"]),
    (["remove-class"], 2, ["required", "name"]),
    (["rename-class", "a"], 2, ["required", "new_name"]),
    (["merge-classes", "a"], 2, ["two or more different classes"]),
    (["merge-classes", "a", "a"], 2, ["two or more different classes"]),
    (["erase-subject"], 2, ["required", "subject"]),
    (["erase-subject", "s", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
    # issue 24: abbreviations are off, a missing file is one line plus --help, the delete confirmation
    (["models", "--token", "abc"], 2, ["--token abc", "$HAGIL_TOKEN", "--token-file"]),
    (["versions", "--mod", "x"], 2, ["unrecognized arguments: --mod x", "did you mean --model?"]),
    (["evaluate", "--globb", "x"], 2, ["--globb", "did you mean --glob?", "hagil client evaluate --help"]),
    (["predict", "--image", "{missing}"], 2, ["no such file", "see `hagil client predict --help`"]),
    (
        ["predict", "--landmarks", "{npz}", "--unknown-threshold", "-1.21e+03", "--top-k", "-2"],
        2,
        ["--top-k"],
    ),
    (["delete-model"], 2, ["required", "MODEL"]),
    (["delete-model", "default"], 2, ["'default'", "no undo", "--yes"]),
]
SERVER_ERRORS = [
    (["predict", "--image", "{photo}", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["predict", "--landmarks", "{npz}", "--version", "99"], "NOT_FOUND", ["99"]),
    (["evaluate", "--landmarks", "{npz}", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["show", "--version", "99"], "NOT_FOUND", ["99"]),
    (["classes", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["versions", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["rollback", "--version", "99"], "NOT_FOUND", ["99"]),
    (["update-class", "nosuch", "--landmarks", "{npz}", "--source", "y"], "NOT_FOUND", ["nosuch"]),
    (["remove-class", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["remove-class", "a", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["rename-class", "nosuch", "x"], "NOT_FOUND", ["nosuch"]),
    (["rename-class", "a", "a\u200bx"], "INVALID_ARGUMENT", ["invisible", "U+200B"]),
    (["rename-class", "a", "B"], "ALREADY_EXISTS", ["looks the same", "'b'"]),
    (["merge-classes", "a", "b", "--into", "L"], "ALREADY_EXISTS", ["looks the same", "'l'"]),
    (["merge-classes", "a", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["erase-subject", "someone", "--model", "nosuch"], "NOT_FOUND", ["nosuch"]),
    (["delete-model", "nosuch", "--yes"], "NOT_FOUND", ["'nosuch' does not exist"]),
    (["delete-model", "Bad/Id", "--yes"], "INVALID_ARGUMENT", ["bad model id"]),
]
# every subcommand with arguments that would be fine if a server were there
VALID = [
    ["predict", "--image", "{photo}"],
    ["add-class", "--landmarks", "{npz}"],
    ["teach", "--name", "x", "--video", "{photo}"],
    ["evaluate", "--landmarks", "{npz}"],
    ["models"],
    ["versions"],
    ["show"],
    ["classes"],
    ["rollback", "--version", "1"],
    ["update-class", "a", "--landmarks", "{npz}", "--source", "y"],
    [
        "update-class",
        "a",
        "--landmarks",
        "{npz}",
        "--source",
        "y",
        "--max-forgetting",
        "5",
        "--forgetting-rule",
        "mean",
    ],
    ["remove-class", "a"],
    ["rename-class", "a", "aa"],
    ["merge-classes", "a", "b"],
    ["erase-subject", "someone"],
    ["predict", "--landmarks", "{npz}", "--unknown-threshold", "-1.21e+03"],  # a negative number: a value
    ["delete-model", "x", "--yes"],
]


def _fill(argv: list[str], files: dict[str, Path]) -> list[str]:
    return [a.format(**files) if a.startswith("{") else a for a in argv]


@pytest.mark.parametrize(("argv", "code", "words"), MISTAKES, ids=[" ".join(m[0]) for m in MISTAKES])
def test_a_mistake_is_one_line_and_exit_2(server, files, capsys, argv, code, words):
    target, _ = server
    got, _, err = hagil(capsys, "client", *_fill(argv, files), "--target", target)
    assert got == code, err
    assert_one_line(err, "error:", *words)
    assert len(err.strip().splitlines()) <= 2 and "usage:" not in err, err  # no usage block unasked


@pytest.mark.parametrize(
    ("argv", "status", "words"), SERVER_ERRORS, ids=[" ".join(m[0]) for m in SERVER_ERRORS]
)
def test_a_server_error_keeps_its_status_code_and_exits_1(server, files, capsys, argv, status, words):
    target, _ = server
    got, _, err = hagil(capsys, "client", *_fill(argv, files), "--target", target)
    assert got == 1, err
    assert_one_line(err, status, *words)


@pytest.mark.parametrize("argv", VALID, ids=[v[0] for v in VALID])
def test_a_refused_connection_says_start_hagil_serve_or_check_target(files, capsys, argv):
    target = f"127.0.0.1:{free_port()}"
    got, _, err = hagil(capsys, "client", *_fill(argv, files), "--target", target)
    assert got == 1, err
    assert_one_line(err, "UNAVAILABLE", target, "hagil serve", "--target")


def test_a_flag_typo_names_the_subcommand_and_its_help_in_one_line(server, capsys):
    code, _, err = hagil(capsys, "client", "evaluate", "--globb", "x", "--target", server[0])
    assert code == 2 and "usage:" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("hagil client evaluate: error: unrecognized arguments: --globb x")
    assert "see `hagil client evaluate --help`" in err


def test_every_parser_refuses_abbreviations_and_the_server_cli_answers_in_one_line(capsys):
    import argparse

    from hagil_client.cli import main as client_main
    from hagil_service.cli.main import build_parser

    def parsers(p: argparse.ArgumentParser):
        yield p
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for child in dict.fromkeys(a.choices.values()):
                    yield from parsers(child)

    every = list(parsers(build_parser()))
    assert len(every) > 30 and [p.prog for p in every if p.allow_abbrev] == []
    for argv in (["serve", "--portt", "5"], ["serve", "--data", "x"], ["bench", "core", "--bogus"]):
        code, _, err = hagil(capsys, *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "usage:" not in err, err
        assert f"see `hagil {argv[0]}" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as info:  # the hagil-client entry point too
        client_main(["models", "--token", "abc"])
    assert info.value.code == 2 and "$HAGIL_TOKEN" in capsys.readouterr().err


def test_broken_pipe_ends_quietly(server):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hagil_service.cli.main",
            "client",
            "--target",
            server[0],
            "versions",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ},
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # like `| head` that has read what it wanted
    err = proc.stderr.read().decode()
    assert proc.wait(60) == 141 and "Traceback" not in err and "BrokenPipe" not in err, err


def test_add_class_creates_a_model_only_with_create_and_says_so(server, files, capsys):
    target, _ = server
    code, _, err = hagil(
        capsys, "client", "add-class", "--landmarks", files["npz"], "--model", "fresh", "--target", target
    )
    assert code == 2 and "--create" in err
    code, out, _ = hagil(capsys, "client", "models", "--target", target)
    assert "fresh" not in out  # nothing was created by the refused call
    code, out, err = hagil(
        capsys, "client", "add-class", "--landmarks", files["npz"], "--model", "fresh", "--create", "--quiet",
        "--target", target,
    )  # fmt: skip
    assert code == 0, err
    assert out.splitlines()[0] == "created model 'fresh' (icarl, mediapipe)"
    assert "model fresh version 1: y, i (+y, i;" in out
    # an existing model needs no --create: the call reaches the server, which refuses a known class
    code, out, err = hagil(capsys, "client", "add-class", "--landmarks", files["npz"], "--name", "i",
                           "--model", "fresh", "--quiet", "--target", target)  # fmt: skip
    assert code == 1 and not out
    assert_one_line(err, "ALREADY_EXISTS", "'i'")


def test_show_prints_whole_numbers_as_integers(server, capsys):
    code, out, _ = hagil(capsys, "client", "show", "--json", "--target", server[0])
    assert code == 0
    import json

    params = json.loads(out)["strategy_params"]
    assert params["epochs_first"] == 10 and isinstance(params["epochs_first"], int)
    assert isinstance(params["lr"], float)


def test_evaluate_quiet_prints_only_the_overall_line(server, files, capsys):
    code, out, _ = hagil(
        capsys, "client", "evaluate", "--images", files["tree"], "--quiet", "--target", server[0]
    )
    assert code == 0
    assert len(out.strip().splitlines()) == 1 and out.startswith("model default version 1: accuracy ")


def test_predict_reports_an_unreadable_image_and_answers_the_others(server, files, capsys):
    target, _ = server
    code, out, err = hagil(
        capsys, "client", "predict", "--image", files["photo"], "--image", files["text"], "--target", target
    )
    assert code == 0, err
    photo_line = next(ln for ln in out.splitlines() if ln.startswith(f"  {files['photo']}: "))
    assert photo_line.split(": ", 1)[1].startswith(("a (", "unknown (closest: a,"))  # answered, not failed
    assert f"{files['text']}: unreadable: " in out and "not an image" in out
    code, _, err = hagil(
        capsys,
        "client",
        "predict",
        "--image",
        files["photo"],
        "--image",
        files["text"],
        "--strict",
        "--target",
        target,
    )
    assert code == 1
    assert_one_line(err, "INVALID_ARGUMENT", "notes.txt")


def test_glob_that_matches_nothing_names_the_folder_and_pattern(tmp_path):
    photo_tree(tmp_path, ["d"], (1,), 2)
    with pytest.raises(UsageError) as info:
        class_folders(tmp_path, ["d"], "hand9_*")
    assert str(info.value) == f"--glob 'hand9_*' matches no image in {tmp_path / 'd'}"
    assert list(class_folders(tmp_path, ["d"], "hand1_*")) == ["d"]


def test_server_messages_name_the_flag_not_the_protocol_field():
    assert user_words("RollbackRequest.version must name the version") == "--version must name the version"
    assert user_words("AddClassRequest.holdout_fraction is 2") == "--holdout is 2"
    assert user_words("model 'x' has no version 3") == "model 'x' has no version 3"


def test_predict_rpc_lists_unreadable_images_unless_strict(server):
    from hagil_client import HagilClient, InvalidArgumentError
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

    good = [pb.ImageInput(data=p.read_bytes(), name=p.name) for p in photos("b", (5,), 2)]
    junk = pb.ImageInput(data=b"\xff\xd8\xffjunk", name="broken.jpg")
    with HagilClient(server[0]) as client:
        resp = client.predict_raw(pb.PredictRequest(images=[good[0], junk, good[1]]))
        assert [h.input_index for h in resp.hands] == [0, 2] and [h.label for h in resp.hands] == ["b", "b"]
        assert [(u.input_index, u.reason.split(":")[0]) for u in resp.images_unreadable] == [
            (1, "image 'broken.jpg'")
        ]
        with pytest.raises(InvalidArgumentError, match="image 'broken.jpg'"):
            client.predict_raw(pb.PredictRequest(images=[good[0], junk], strict=True))
        with pytest.raises(InvalidArgumentError, match="image 'broken.jpg'"):  # nothing usable at all
            client.predict_raw(pb.PredictRequest(images=[junk]))


def test_jobs_and_job_show_what_each_job_became(server, capsys):
    import json

    code, out, err = hagil(capsys, "client", "jobs", "--json", "--target", server[0])
    assert code == 0, err
    first = json.loads(out)["jobs"][-1]  # the oldest: the fixture's AddClass
    assert (first["state"], first["version"], first["operation"]) == ("committed", 1, "add")
    code, out, _ = hagil(capsys, "client", "job", first["job_id"], "--target", server[0])
    assert code == 0 and out.startswith(f"{first['job_id']} add on ") and "committed -> version 1" in out
    code, _, err = hagil(capsys, "client", "job", "nope", "--target", server[0])
    assert code == 1
    assert_one_line(err, "NOT_FOUND", "has no job 'nope'")
    code, _, err = hagil(capsys, "client", "job", "x" * 100, "--target", server[0])
    assert code == 1
    assert_one_line(err, "INVALID_ARGUMENT", "GetJob needs the job_id")


def test_one_unreadable_photo_names_the_file_and_skip_unreadable_teaches_the_rest(server, tmp_path, capsys):
    target, _ = server
    folder = tmp_path / "y"
    folder.mkdir()
    for p in photos("y", (1,), 4):
        (folder / p.name).write_bytes(p.read_bytes())
    good = sorted(folder.iterdir())[0].read_bytes()
    (folder / "truncated.jpeg").write_bytes(good[: len(good) // 2])  # a copy cut off halfway
    argv = ["client", "add-class", "--images", folder, "--name", "y", "--model", "skipper", "--create"]
    code, out, err = hagil(capsys, *argv, "--quiet", "--target", target)
    assert code == 1 and not out, err
    assert_one_line(err, "INVALID_ARGUMENT", "'truncated.jpeg'", "--skip-unreadable")
    code, out, err = hagil(capsys, *argv, "--skip-unreadable", "--quiet", "--target", target)
    assert code == 0, err
    skipped = [ln for ln in err.splitlines() if ln.startswith("skipped ")]
    assert len(skipped) == 1 and "'truncated.jpeg'" in skipped[0] and "truncated or damaged" in skipped[0]
    assert "Traceback" not in err and "model skipper version 1: y" in out


def test_a_target_whose_name_does_not_resolve_says_so(capsys, monkeypatch):
    code, _, err = hagil(capsys, "client", "models", "--target", "localhsot.invalid:50051")
    assert code == 2, err
    assert_one_line(err, "error:", "--target localhsot.invalid:50051", "'localhsot.invalid' does not resolve")
    monkeypatch.setenv("HAGIL_TARGET", "nosuch.invalid:5")
    code, _, err = hagil(capsys, "client", "versions")
    assert code == 2 and "$HAGIL_TARGET nosuch.invalid:5" in err and "does not resolve" in err, err


def test_unauthenticated_says_where_the_token_goes(tmp_path, capsys, monkeypatch):
    tokens = [{"name": "t", "token": "right-token-0123456789abcdef", "roles": ["teach"]}]
    with running(settings(tmp_path, security={"tokens": tokens})) as srv:
        target = f"127.0.0.1:{srv.port}"
        monkeypatch.delenv("HAGIL_TOKEN", raising=False)
        code, _, err = hagil(capsys, "client", "models", "--target", target)
        assert code == 1
        assert_one_line(err, "UNAUTHENTICATED", "needs a token", "$HAGIL_TOKEN", "--token-file FILE")
        wrong = tmp_path / "wrong-token"
        wrong.write_text("wrong-token-0123456789abcdef")
        code, _, err = hagil(capsys, "client", "models", "--target", target, "--token-file", wrong)
        assert code == 1
        assert_one_line(err, "UNAUTHENTICATED", f"the token in {wrong} was refused")
        monkeypatch.setenv("HAGIL_TOKEN", "right-token-0123456789abcdef")
        code, out, err = hagil(capsys, "client", "models", "--target", target)
        assert code == 0 and not err, err


def test_erasing_someone_with_nothing_left_says_so(server, capsys):
    code, out, err = hagil(capsys, "client", "erase-subject", "nobody-here", "--target", server[0])
    assert code == 0, err
    assert out.strip() == "nothing of 'nobody-here' was left to erase in model 'default'; nothing changed"
    assert "None" not in out


def test_a_second_serve_on_a_busy_port_says_which_port_by_whom_and_which_flag(tmp_path):
    import socket

    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    port = holder.getsockname()[1]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "hagil_service.cli.main", "serve", "--port", str(port),
             "--data-dir", str(tmp_path / "data"), "--metrics-port", "off"],
            capture_output=True, text=True, timeout=120, env={**os.environ},
        )  # fmt: skip
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr  # no native gRPC line (E... add_port.cc), no GRPC_VERBOSITY advice
    assert f"port {port} on 127.0.0.1 is already taken by pid {os.getpid()}" in lines[0]
    assert "--port N" in lines[0] and "server.port" in lines[0]
