"""Entry-point registry (with a third-party backend), the instance pool, and the precomputed backend."""

from __future__ import annotations

import textwrap
import threading
import time

import numpy as np
import pytest

from hagil_service.common.errors import (
    FailedPreconditionError,
    InvalidInputError,
    NotFoundError,
    ResourceExhaustedError,
)
from hagil_service.landmarks import (
    BACKEND_GROUP,
    InstancePool,
    LandmarkBackend,
    available_backends,
    load_backend,
)


def test_builtin_backends_are_found_by_entry_point():
    assert {"mediapipe", "precomputed"} <= set(available_backends())
    backend = load_backend("precomputed")
    assert isinstance(backend, LandmarkBackend) and backend.name == "precomputed"


def test_unknown_backend_and_bad_params_are_named():
    with pytest.raises(NotFoundError, match="unknown landmark backend 'nope'; installed: .*mediapipe"):
        load_backend("nope")
    with pytest.raises(InvalidInputError, match="num_hands"):
        load_backend("mediapipe", {"num_hands": "0"})
    with pytest.raises(InvalidInputError, match="bogus"):
        load_backend("precomputed", {"bogus": 1})
    with pytest.raises(InvalidInputError, match="padding"):
        load_backend("mediapipe", {"padding": "lots"})


def _install_fake_distribution(root, body: str, entry: str) -> None:
    """A distribution on sys.path that registers a backend, as `pip install some-plugin` would."""
    (root / "fake_hand_backend.py").write_text(textwrap.dedent(body))
    info = root / "fake_hand_backend-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-hand-backend\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{BACKEND_GROUP}]\n{entry}\n")


FAKE = """
    import numpy as np
    from pydantic import Field
    from hagil_service.landmarks import BackendParams, HandDetection, LandmarkBackend, bbox_of

    class Params(BackendParams):
        offset: float = Field(0.25, description="where the fake hand sits")

    class FakeBackend(LandmarkBackend):
        name = "fake"
        Params = Params
        version = "fake-0.1"

        def detect(self, image):
            lm = np.full((21, 3), self.params.offset, np.float32)
            return [HandDetection(lm, None, "Right", 1.0, bbox_of(lm), 0.5)]

    class NotABackend:
        pass
"""


def test_a_third_party_backend_needs_no_change_here(tmp_path, monkeypatch):
    _install_fake_distribution(
        tmp_path, FAKE, "fake = fake_hand_backend:FakeBackend\nbroken = fake_hand_backend:NotABackend"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "fake" in available_backends()
    backend = load_backend("fake", {"offset": "0.5"})
    (hand,) = backend.detect(np.zeros((4, 4, 3), np.uint8))
    assert hand.landmarks[0, 0] == pytest.approx(0.5) and backend.version == "fake-0.1"
    # the base class gives every backend per-frame video and a clear refusal of landmarks
    assert len(backend.detect_video(np.zeros((4, 4, 3), np.uint8), 0)) == 1
    with pytest.raises(InvalidInputError, match="send an image"):
        backend.detect_landmarks(np.zeros((21, 3)))
    with pytest.raises(NotFoundError, match="not a LandmarkBackend"):
        load_backend("broken")
    with pytest.raises(InvalidInputError, match="offset"):
        load_backend("fake", {"offset": "x"})


# -- pool ----------------------------------------------------------------------------------------


def test_pool_bounds_concurrency_and_reuses_instances():
    made, active, peak = [], [0], [0]
    lock = threading.Lock()
    pool = InstancePool(lambda: made.append(object()) or made[-1], max_size=2, timeout_s=10)

    def work():
        for _ in range(3):
            with pool.lease():
                with lock:
                    active[0] += 1
                    peak[0] = max(peak[0], active[0])
                time.sleep(0.01)
                with lock:
                    active[0] -= 1

    threads = [threading.Thread(target=work) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak[0] == 2 and len(made) == 2 and pool.size == 2 and pool.idle == 2


def test_pool_times_out_when_full_and_drops_broken_instances():
    closed = []
    pool = InstancePool(object, max_size=1, closer=closed.append, timeout_s=0.05)
    with pool.lease(), pytest.raises(ResourceExhaustedError, match="busy"), pool.lease():
        pass
    with pytest.raises(RuntimeError), pool.lease() as inst:
        raise RuntimeError("landmarker failed")
    assert closed == [inst] and pool.size == 0  # not handed out again
    with pool.lease() as fresh:
        assert fresh is not inst
    pool.close()
    assert closed[-1] is fresh
    with pytest.raises(FailedPreconditionError), pool.lease():
        pass


# -- precomputed ---------------------------------------------------------------------------------


def test_precomputed_wraps_landmarks_without_detecting():
    backend = load_backend("precomputed")
    lm2 = np.random.default_rng(0).uniform(0.2, 0.8, (21, 2))
    (hand,) = backend.detect_landmarks(lm2, handedness="Right", handedness_score=0.8)
    np.testing.assert_allclose(hand.landmarks[:, :2], lm2, rtol=1e-6)
    assert (hand.landmarks[:, 2] == 0).all() and hand.world_landmarks is None
    assert hand.handedness == "Right" and hand.handedness_score == pytest.approx(0.8) and hand.score == 1.0
    batch = np.random.default_rng(1).uniform(-1, 1, (3, 21, 3))
    hands = backend.detect_landmarks(batch, handedness=["Left", "Right", ""])
    assert len(hands) == 3 and [h.handedness for h in hands] == ["Left", "Right", ""]
    assert hands[0].bbox[0] < 0  # not clipped by default: wrist-relative input is fine
    assert hands[2].handedness_score == 0.0


@pytest.mark.parametrize(
    ("landmarks", "message"),
    [
        (np.zeros((20, 3)), "shape"),
        (np.zeros((21, 4)), "shape"),
        (np.full((21, 2), np.nan), "NaN"),
        (np.array([["a"] * 3] * 21), "numeric"),
    ],
)
def test_precomputed_rejects_bad_landmarks(landmarks, message):
    with pytest.raises(InvalidInputError, match=message):
        load_backend("precomputed").detect_landmarks(landmarks)


def test_precomputed_refuses_images_and_mirrors_left_hands():
    backend = load_backend("precomputed", {"mirror_left": "true"})
    with pytest.raises(InvalidInputError, match="takes landmarks"):
        backend.detect(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="takes landmarks"):
        backend.detect_video(np.zeros((8, 8, 3), np.uint8), 0)
    lm = np.random.default_rng(2).uniform(0.1, 0.4, (21, 3))
    left, right = backend.detect_landmarks(np.stack([lm, lm]), handedness=["Left", "Right"])
    np.testing.assert_allclose(left.landmarks[:, 0], 1 - lm[:, 0], rtol=1e-6)
    assert left.mirrored and left.handedness == "Left" and not right.mirrored
    with pytest.raises(InvalidInputError, match="2 handedness values for 1 hands"):
        backend.detect_landmarks(lm, handedness=["Left", "Right"])
