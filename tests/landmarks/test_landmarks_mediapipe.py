"""The mediapipe backend on real Massey photos: detection, agreement, padding, small images, mirroring,
several hands, threads, video tracking and bad input. One fixed sample of 144 photos (4 per class)."""

from __future__ import annotations

import re
import threading
import time

import cv2
import numpy as np
import pytest
from landmark_helpers import load_rgb, max_xy_error, reference, requires_massey, sample_files

from hagil_service.common.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.landmarks import decode_image, load_backend

pytestmark = requires_massey


@pytest.fixture(scope="module")
def backend():
    b = load_backend("mediapipe")
    yield b
    b.close()


@pytest.fixture(scope="module")
def photos():
    files = sample_files()
    return files, [load_rgb(f) for f in files]


@pytest.fixture(scope="module")
def found(backend, photos):
    files, images = photos
    return {f: backend.detect(img) for f, img in zip(files, images, strict=True)}


def test_sample_covers_every_class_and_subject(photos):
    from landmark_helpers import subject_of

    files, _ = photos
    assert len(files) == 144
    assert len({f.split("/")[0] for f in files}) == 36
    assert {subject_of()[f] for f in files} == {1, 2, 3, 4, 5}


def test_hands_found_on_at_least_98_percent(found):
    rate = np.mean([len(h) > 0 for h in found.values()])
    assert rate >= 0.98, f"detection rate {rate:.3f}"


def test_landmarks_agree_with_the_legacy_extraction(found):
    ref = reference()
    errs = [max_xy_error(h[0].landmarks, ref[f]) for f, h in found.items() if h and f in ref]
    assert len(errs) >= 135
    assert np.median(errs) < 0.05, f"median max |dx|,|dy| = {np.median(errs):.4f}"
    assert np.percentile(errs, 90) < 0.1


def test_every_field_is_filled_in_and_plausible(found, backend):
    assert re.fullmatch(r"mediapipe-1\.2\.\d+/hand_landmarker\.task:[0-9a-f]{12}", backend.version)
    for hands in found.values():
        for h in hands:
            assert h.landmarks.shape == (21, 3) and h.landmarks.dtype == np.float32
            assert h.world_landmarks is not None and h.world_landmarks.shape == (21, 3)
            assert np.abs(h.world_landmarks).max() < 0.3  # metres, around the hand's centre
            assert h.handedness in ("Left", "Right") and 0.5 <= h.handedness_score <= 1.0
            x0, y0, x1, y1 = h.bbox
            assert 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1
            inside = (h.landmarks[:, 0] >= x0 - 1e-6) & (h.landmarks[:, 0] <= x1 + 1e-6)
            assert inside.mean() > 0.9  # only points past the image edge fall outside the clipped box
            # coordinates are of the 200 x 200 photo, not of the padded 400 x 400 input
            assert h.landmarks[:, :2].min() > -0.25 and h.landmarks[:, :2].max() < 1.25
            assert 0 < h.score <= 1
    right = np.mean([h[0].handedness == "Right" for h in found.values() if h])
    assert right > 0.9  # Massey signers use their right hand; Tasks reports the subject's hand


def test_padding_is_what_makes_tight_crops_work(photos):
    files, images = photos
    bare = load_backend("mediapipe", {"padding": 0, "num_hands": 1, "retries": []})  # one bare attempt
    try:
        rate = np.mean([len(bare.detect(img)) > 0 for img in images[::2]])
    finally:
        bare.close()
    assert rate < 0.9, f"without padding {rate:.2f}: the sample no longer shows the problem"


def test_retry_mode_pads_only_when_needed(photos):
    files, images = photos
    retry = load_backend("mediapipe", {"pad_mode": "retry", "num_hands": 1})
    try:
        rate = np.mean([len(retry.detect(img)) > 0 for img in images[::4]])
    finally:
        retry.close()
    assert rate >= 0.95


def test_small_phone_sized_images_are_upscaled_and_mapped_back(backend, photos, found):
    files, images = photos
    errs, hits = [], 0
    for f, img in list(zip(files, images, strict=True))[::4]:
        small = cv2.resize(img, (100, 100), interpolation=cv2.INTER_AREA)
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        small = decode_image(jpg.tobytes())
        t = backend.plan_input(small, backend.params.padding)
        assert (t.scaled_width, t.scaled_height) == (192, 192)  # min_size kicks in
        hands = backend.detect(small)
        hits += bool(hands)
        if hands and found[f]:
            errs.append(max_xy_error(hands[0].landmarks, found[f][0].landmarks))
    assert hits >= 0.95 * len(images[::4])
    assert np.median(errs) < 0.05  # same normalised landmarks as on the 200 x 200 original


def test_flipped_image_flips_handedness_and_mirror_left_restores_the_frame(backend, photos, found):
    files, images = photos
    mirror = load_backend("mediapipe", {"mirror_left": True})
    try:
        flips, errs, restored = 0, [], []
        pairs = [(f, img) for f, img in zip(files, images, strict=True) if found[f]][::4]
        for f, img in pairs:
            orig = found[f][0]
            flipped = np.ascontiguousarray(img[:, ::-1])
            (h,) = backend.detect(flipped)[:1] or [None]
            if h is None:
                continue
            flips += h.handedness != orig.handedness
            errs.append(
                max_xy_error(np.column_stack([1 - h.landmarks[:, 0], h.landmarks[:, 1:]]), orig.landmarks)
            )
            m = mirror.detect(flipped)[0]
            if m.handedness == "Left":
                assert m.mirrored
                restored.append(max_xy_error(m.landmarks, orig.landmarks))
        assert flips >= 0.9 * len(pairs)
        assert np.median(errs) < 0.05
        assert len(restored) >= 0.9 * len(pairs) and np.median(restored) < 0.05
    finally:
        mirror.close()


def test_two_hands_are_both_reported_left_to_right(backend):
    img = load_rgb("5/hand1_5_bot_seg_1_cropped.jpeg")
    two = np.ascontiguousarray(np.concatenate([img, np.zeros((200, 100, 3), np.uint8), img[:, ::-1]], axis=1))
    hands = backend.detect(two)
    assert len(hands) == 2
    a, b = hands
    assert a.bbox[2] < 0.5 < b.bbox[0]  # left photo first, each hand inside its own half
    assert {a.handedness, b.handedness} == {"Left", "Right"}
    assert backend.detect(two)[0].bbox == a.bbox  # stable


def test_concurrent_callers_get_the_same_answers_as_one_caller(photos, found):
    files, images = photos
    subset = list(zip(files, images, strict=True))[::6]
    pooled = load_backend("mediapipe", {"max_instances": 2})
    results: dict[tuple[int, str], list] = {}
    errors: list[BaseException] = []

    def worker(tid: int) -> None:
        try:
            for f, img in subset[tid::2] + subset[: len(subset) // 3]:
                results[(tid, f)] = pooled.detect(img)
        except BaseException as exc:  # noqa: BLE001 - surfaced below
            errors.append(exc)

    try:
        threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert pooled.pool.size <= 2
        for (_, f), hands in results.items():
            assert len(hands) == len(found[f])
            for got, want in zip(hands, found[f], strict=True):
                np.testing.assert_allclose(got.landmarks, want.landmarks, atol=1e-4)
    finally:
        pooled.close()


def test_video_mode_tracks_per_stream_and_checks_timestamps():
    video = load_backend("mediapipe", {"max_streams": 2})
    try:
        img = load_rgb("5/hand1_5_bot_seg_1_cropped.jpeg")
        wrist_x = []
        for k in range(6):  # the hand slides 4 px right per frame
            frame = cv2.warpAffine(img, np.float32([[1, 0, 4 * k], [0, 1, 0]]), (200, 200))
            (hand,) = video.detect_video(frame, timestamp_ms=33 * k, stream_id="cam-1")
            wrist_x.append(float(np.median(hand.landmarks[:, 0])))
        steps = np.diff(wrist_x) * 200
        assert np.all(steps > 1) and abs(np.median(steps) - 4) < 1.5, steps
        with pytest.raises(InvalidInputError, match="not after the previous frame"):
            video.detect_video(img, timestamp_ms=33 * 5, stream_id="cam-1")
        assert len(video.detect_video(img, timestamp_ms=0, stream_id="cam-2")) == 1  # own clock
        assert video.stream_count == 2
        video.detect_video(img, timestamp_ms=0, stream_id="cam-3")  # evicts cam-1, least recently used
        assert video.stream_count == 2
        assert len(video.detect_video(img, timestamp_ms=0, stream_id="cam-1")) == 1  # a fresh stream
        assert video.close_stream("cam-1") and not video.close_stream("cam-1")
        with pytest.raises(InvalidInputError, match=">= 0"):
            video.detect_video(img, timestamp_ms=-1, stream_id="cam-9")
    finally:
        video.close()


def test_busy_pool_raises_resource_exhausted():
    b = load_backend("mediapipe", {"max_instances": 1, "acquire_timeout_s": 0.05})
    try:
        with b.pool.lease(), pytest.raises(ResourceExhaustedError):
            b.detect(np.zeros((64, 64, 3), np.uint8))
        assert b.detect(np.zeros((64, 64, 3), np.uint8)) == []  # nothing there, no error
    finally:
        b.close()


def test_bad_input_and_bad_models_are_named(backend, tmp_path):
    with pytest.raises(InvalidInputError, match="uint8"):
        backend.detect(np.zeros((10, 10, 3), np.float64))
    with pytest.raises(InvalidInputError, match="not images|send an image"):
        backend.detect_landmarks(np.zeros((21, 3)))
    with pytest.raises(InvalidInputError, match="is not a file"):
        load_backend("mediapipe", {"model_path": str(tmp_path / "none.task")})
    junk = tmp_path / "junk.task"
    junk.write_bytes(b"not a model" * 100)
    with pytest.raises(InvalidInputError, match="cannot load mediapipe model"):
        load_backend("mediapipe", {"model_path": str(junk)})


def test_a_backend_nobody_closes_is_collected_and_its_landmarkers_closed():
    import gc
    import weakref

    b = load_backend("mediapipe")
    b.detect(np.zeros((64, 64, 3), np.uint8))
    pool, ref = b.pool, weakref.ref(b)
    del b
    gc.collect()
    assert ref() is None  # nothing (pool factory, finalizer, exit hook) keeps it alive
    deadline = time.monotonic() + 30  # the closer thread closes what the collector queued
    while pool.size and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pool.size == 0


def test_a_collected_backend_is_closed_on_the_closer_thread_not_where_the_collector_ran(monkeypatch):
    """CI hung once: the collector ran a lost backend's finalizer inside HandLandmarker.detect, while
    MediaPipe's dispatcher held its executor's lock, and closing submitted to that same executor. So
    the finalizer only queues; the landmarkers are closed on a thread of their own."""
    import threading

    from hagil_backends import mediapipe_backend

    ran_on: list[str] = []
    real = mediapipe_backend._close_all

    def recording(*parts):
        ran_on.append(threading.current_thread().name)
        real(*parts)

    monkeypatch.setattr(mediapipe_backend, "_close_all", recording)
    b = load_backend("mediapipe")
    b.detect(np.zeros((64, 64, 3), np.uint8))
    pool = b.pool
    b._finalizer()  # what the collector calls, wherever it happens to run
    deadline = time.monotonic() + 30
    while pool.size and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pool.size == 0 and ran_on == ["hagil-mediapipe-closer"]
    b.close()  # already closed: nothing left to close, nothing raised
    assert ran_on == ["hagil-mediapipe-closer"]
