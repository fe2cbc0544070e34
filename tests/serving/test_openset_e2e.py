"""Open set end to end over gRPC against a real `hagil serve`, with real Massey photos.

Teach three classes from photos, predict photos of a fourth: the answer must be "unknown" with
the closest class still named. Also: the calibrated threshold in VersionInfo, a per-request
threshold, Evaluate's unknown counts, confusability (warn, and reject with FAILED_PRECONDITION).
"""

from __future__ import annotations

import numpy as np
import pytest
from service_helpers import e2e_server, landmarks, photos, requires_landmarks, requires_photos

from hagil_client import HagilClient
from hagil_client.cli import main as client_main
from hagil_client.errors import FailedPreconditionError

pytestmark = [requires_photos, requires_landmarks, pytest.mark.slow]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    models = {
        "strict": {"teaching": {"on_confusable": "reject", "confusable_share": 0.3}},
        "closed": {"open_set": {"enabled": False}},
    }
    yield from e2e_server(tmp_path_factory.mktemp("openset"), workers=1, models=models)


def test_three_classes_from_photos_then_a_fourth_is_unknown(server, capsys):
    with HagilClient(server.target) as client:
        v = client.add_class({c: photos(c, (1, 2), 25) for c in "abl"}, model_id="abl")
        assert v.open_set["score"] == "prior-cosine"  # the service default: the shipped prior's space
        assert v.open_set["source"] == "prior+held-out" and v.open_set["samples"] >= 10
        assert v.open_set["accepted"] >= 0.9 and v.open_set["has_threshold"]
        assert "held-out hand(s)" in v.open_set["description"]
        unseen = photos("y", (5,), 8)
        pred = client.predict(unseen, model_id="abl")
        assert len(pred.hands) >= 6
        unknown = [h for h in pred.hands if h.unknown]
        # y shares l's thumb: half or more of a stranger's y come back unknown (hagil bench fewshot,
        # 3 classes from 20 photos: 61-85 % of untaught letters rejected; docs/RESULTS.md section 15)
        assert len(unknown) >= 0.5 * len(pred.hands)
        assert all(h.label in "abl" and h.top_k for h in unknown)  # the closest class still comes back
        assert all(h.knownness < h.unknown_threshold for h in unknown)
        known = client.predict([p for c in "abl" for p in photos(c, (5,), 4)], model_id="abl")
        assert np.mean([not h.unknown for h in known.hands]) >= 0.6
        # a caller's own threshold overrides the calibrated one
        lenient = client.predict(unseen, model_id="abl", unknown_threshold=-1e30)
        assert not any(h.unknown for h in lenient.hands)

    assert (
        client_main(["--target", server.target, "predict", "--model", "abl", "--image", str(unseen[0])]) == 0
    )
    out = capsys.readouterr().out
    assert "unknown (closest: " in out
    assert client_main(["--target", server.target, "versions", "--model", "abl"]) == 0
    assert "unknown below" in capsys.readouterr().out


def test_five_photos_of_one_person_then_everyone_either_hand(server, tmp_path):
    """The user's regime: 5 photos per letter of person 1, then person 5's photos of them (accepted,
    and the same photos flipped: the other hand), and a fourth letter (unknown)."""
    import cv2

    with HagilClient(server.target) as client:
        v = client.add_class({c: photos(c, (1,), 5) for c in "abl"}, model_id="handful")
        assert v.open_set["has_threshold"] and v.open_set["score"] == "prior-cosine"
        theirs = [(c, p) for c in "abl" for p in photos(c, (5,), 8)]
        flipped = []
        for i, (_, p) in enumerate(theirs):
            f = tmp_path / f"flip{i}.jpg"
            assert cv2.imwrite(str(f), cv2.imread(str(p))[:, ::-1])
            flipped.append(f)
        for files in ([p for _, p in theirs], flipped):
            pred = client.predict(files, model_id="handful")
            by_image = {h.input_index: h for h in pred.hands}
            assert len(by_image) >= 0.9 * len(theirs)
            accepted = [i for i, h in by_image.items() if not h.unknown]
            assert len(accepted) >= 0.8 * len(by_image), [h.shown for h in by_image.values()]
            right = [i for i in accepted if by_image[i].label == theirs[i][0]]
            assert len(right) >= 0.85 * len(accepted), [h.shown for h in by_image.values()]
        fourth = client.predict(photos("y", (5,), 8), model_id="handful")
        fourth_shown = [h.shown for h in fourth.hands]
        assert sum(h.unknown for h in fourth.hands) >= 0.75 * len(fourth.hands), fourth_shown
        ev = client.evaluate({c: photos(c, (5,), 8) for c in "abl"}, model_id="handful")
        assert ev.correct == sum(c.correct for c in ev.per_class) <= ev.closed_set_correct
        assert ev.unknown == sum(ev.confusion_unknown) == sum(c.unknown for c in ev.per_class)
        rows = np.asarray(ev.confusion_matrix).sum(axis=1) + np.asarray(ev.confusion_unknown)
        assert rows.tolist() == [c.samples for c in ev.per_class]  # every hand answered once


def test_evaluate_counts_unknown_per_class_and_open_set_can_be_off(server):
    samples = {c: landmarks(c, (1, 2), 25) for c in "abl"}
    with HagilClient(server.target) as client:
        client.add_class(samples, model_id="closed")
        client.add_class(samples, model_id="lm")
        y = landmarks("y", (5,), 10)
        assert not any(h.unknown for h in client.predict(landmarks=y, model_id="closed").hands)
        assert sum(h.unknown for h in client.predict(landmarks=y, model_id="lm").hands) >= 5  # most
        ev = client.evaluate({c: landmarks(c, (5,), 10) for c in "abl"}, model_id="lm")
        counts = {c.label: c.unknown for c in ev.per_class}
        assert set(counts) == set("abl")
        assert all(0 <= n <= 10 for n in counts.values())
        predicted = client.predict(
            landmarks=np.concatenate([landmarks(c, (5,), 10) for c in "abl"]), model_id="lm"
        )
        assert sum(counts.values()) == sum(h.unknown for h in predicted.hands)


def test_confusable_class_warns_or_is_rejected(server):
    base = {c: landmarks(c, (1, 2), 25) for c in "abl"}
    twin = {"a2": landmarks("a", (1, 2), 40)[25:]}  # more photos of `a` under another name
    with HagilClient(server.target) as client:
        client.add_class(base, model_id="warned")
        messages: list[str] = []
        v = client.add_class(twin, model_id="warned", on_progress=lambda p: messages.append(p.message))
        assert any("a2 looks like a (" in m for m in messages)
        before = [c for c in v.confusable if c.get("when") == "before"]
        assert before and before[0]["existing"] == "a" and before[0]["share"] >= 0.3

        client.add_class(base, model_id="strict")
        with pytest.raises(FailedPreconditionError, match=r"a2 looks like a \(\d+% of its samples\)"):
            client.add_class(twin, model_id="strict")
        assert client.get_version("strict").class_names == list("abl")  # nothing committed


def test_stream_hysteresis_holds_a_new_label_and_unknown_is_smoothed(server):
    samples = {c: landmarks(c, (1, 2), 25) for c in "abl"}
    a, b = landmarks("a", (5,), 1)[0], landmarks("b", (5,), 1)[0]
    with HagilClient(server.target) as client:
        client.add_class(samples, model_id="stream")
        ys = landmarks("y", (5,), 10)  # the y least like a, b, l: what hysteresis does is under test
        y = ys[int(np.argmin([h.knownness for h in client.predict(landmarks=ys, model_id="stream").hands]))]
        plain = [client.predict(landmarks=h[None], model_id="stream").hands[0] for h in (a, b, y)]
        assert [h.label for h in plain[:2]] == ["a", "b"] and not plain[0].unknown and plain[2].unknown
        seq = [a, a, b, a, b, b, b, y, y, y]
        frames = list(client.stream_predict([h[None] for h in seq], model_id="stream", hold_frames=3))
        shown = ["?" if f.hands[0].unknown else f.hands[0].label for f in frames]
        # b flickers once (not held), then holds from its 3rd frame in a row; unknown likewise
        assert shown == ["a", "a", "a", "a", "a", "a", "b", "b", "b", "?"]
        assert frames[4].hands[0].raw_label == "b"
        smooth = list(
            client.stream_predict([h[None] for h in [a, a, a, y]], model_id="stream", smoothing_window=4)
        )
        last = smooth[3].hands[0]
        expected = np.median([plain[0].knownness] * 3 + [plain[2].knownness])  # the window's median
        assert last.knownness == pytest.approx(expected, rel=1e-4)
        # one unknown frame after three known ones does not turn the window unknown
        assert not last.unknown and last.smoothed_frames == 4 and plain[2].unknown
        gone = list(
            client.stream_predict([h[None] for h in [a, y, y, y]], model_id="stream", smoothing_window=4)
        )
        assert gone[3].hands[0].unknown  # ... but a window of mostly unknown frames does
