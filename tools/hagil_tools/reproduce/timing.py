"""Execution times: MediaPipe per image, features and inference per hand, and learning one new class.

Measured in the main process with one torch thread while nothing else of the suite runs (the
process pool starts afterwards). The paper learns class 28 after 27 of the Kaggle ASL Alphabet;
`borisgraudt_asl_letters` has 26 classes, so here the model learns class 26 after 25, with the
paper's 15 epochs and 5 exemplars per class, on the training split (frame blocks).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hagil_service.common.errors import HagilError
from hagil_service.learning.data import load_dataset
from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_tools.bench.timer import median_us
from hagil_tools.experiments import SplitConfig, make_split
from hagil_tools.reproduce.base import (
    ASL,
    PHOTOS,
    Experiment,
    ExperimentOutput,
    Progress,
    RenderContext,
    Settings,
)
from hagil_tools.reproduce.common import write_outputs
from hagil_tools.reproduce.report import table

PAPER = {
    "mediapipe_ms": "34.2 ms",
    "features_us": "2.73 ms",
    "inference_us": "608 µs",
    "hagil_s": "7.76 s",
    "joint_s": "79.73 s",
    "ratio": "10.3",
}
LEARN_EPOCHS = 15
OLD_MODEL_EPOCHS = 10
"""Epochs that train the 25-class starting model: it only sets the state, the timed step is the next one."""


def _photo_sample(root: Path, n: int) -> list[Path]:
    files = sorted(root.glob("*/*.jpeg")) + sorted(root.glob("*/*.jpg")) + sorted(root.glob("*/*.png"))
    if not files:
        raise FileNotFoundError(f"no images under {root}")
    step = max(1, len(files) // n)
    return files[::step][:n]


def _on_canvas(image: np.ndarray, width: int = 640, height: int = 480) -> np.ndarray:
    """The photo centred on a black webcam-sized frame."""
    h, w = image.shape[:2]
    canvas = np.zeros((height, width, 3), np.uint8)
    y, x = (height - h) // 2, (width - w) // 2
    canvas[y : y + h, x : x + w] = image
    return canvas


def measure_mediapipe(root: Path, n: int, progress: Progress | None = None) -> dict[str, Any]:
    """Decode + detect per photo with the default backend settings, and on a 640 x 480 frame."""
    from hagil_service.landmarks import decode_image, load_backend

    files = _photo_sample(root, n)
    out: dict[str, Any] = {"images": len(files), "photo_dir": root.name}
    decode, detect, found = [], [], 0
    images = []
    with load_backend("mediapipe", {"max_instances": 1, "num_hands": 1}) as backend:
        out["backend"] = backend.describe()
        warm = decode_image(files[0].read_bytes())
        for _ in range(3):
            backend.detect(warm)
        for f in files:
            data = f.read_bytes()
            t0 = time.perf_counter()
            image = decode_image(data)
            t1 = time.perf_counter()
            hands = backend.detect(image)
            t2 = time.perf_counter()
            decode.append(t1 - t0)
            detect.append(t2 - t1)
            found += bool(hands)
            images.append(image)
            if progress:
                progress(1)
    out["image_shape"] = list(images[0].shape)
    out["decode_ms"] = float(np.median(decode) * 1e3)
    out["detect_ms"] = float(np.median(detect) * 1e3)
    out["detect_ms_p90"] = float(np.percentile(detect, 90) * 1e3)
    out["detection_rate"] = found / len(files)
    frame = []
    with load_backend("mediapipe", {"max_instances": 1, "num_hands": 1, "padding": 0.0}) as backend:
        canvases = [_on_canvas(im) for im in images]
        for _ in range(3):
            backend.detect(canvases[0])
        for c in canvases:
            t = time.perf_counter()
            backend.detect(c)
            frame.append(time.perf_counter() - t)
            if progress:
                progress(1)
    out["frame_640x480_detect_ms"] = float(np.median(frame) * 1e3)
    return out


def measure_learning(
    dataset: Path, old_classes: int, repeats: int, progress: Progress | None = None
) -> tuple[dict[str, Any], IncrementalLearner, np.ndarray]:
    """Median time for HAGIL and Joint to learn one more class after ``old_classes``."""
    data = load_dataset(dataset)
    split = make_split(data, SplitConfig())
    train = split.train
    params = {"epochs_first": OLD_MODEL_EPOCHS, "epochs_incremental": LEARN_EPOCHS}
    hagil_s: list[float] = []
    joint_s: list[float] = []
    hagil_train: list[float] = []
    joint_train: list[float] = []
    samples: dict[str, int] = {}
    last: IncrementalLearner | None = None
    for rep in range(repeats):
        order = np.random.default_rng(rep).permutation(len(train.class_names))[: old_classes + 1]
        old, new = order[:-1].tolist(), order[-1:].tolist()
        for strategy, times, train_times in (
            ("icarl", hagil_s, hagil_train),
            ("joint", joint_s, joint_train),
        ):
            lrn = IncrementalLearner(LearnerConfig(strategy=strategy, strategy_params=params, seed=rep))
            lrn.learn(train.by_class(old))
            t = time.perf_counter()
            report = lrn.learn(train.by_class(new))
            times.append(time.perf_counter() - t)
            train_times.append(report.train_seconds)
            samples[strategy] = report.samples
            if strategy == "icarl":
                last = lrn
            if progress:
                progress(1)
    assert last is not None
    hand = train.landmarks[0]
    res = {
        "dataset": data.name,
        "split": split.description,
        "old_classes": old_classes,
        "repeats": repeats,
        "epochs": LEARN_EPOCHS,
        "old_model_epochs": OLD_MODEL_EPOCHS,
        "hagil_s": float(np.median(hagil_s)),
        "joint_s": float(np.median(joint_s)),
        "hagil_train_loop_s": float(np.median(hagil_train)),
        "joint_train_loop_s": float(np.median(joint_train)),
        "hagil_samples": samples["icarl"],
        "joint_samples": samples["joint"],
        "ratio": float(np.median(np.array(joint_s) / np.array(hagil_s))),
    }
    return res, last, hand


def measure_inference(learner: IncrementalLearner, hand: np.ndarray, n: int) -> dict[str, Any]:
    ext = FeatureExtractor(FeatureSpec())
    x = torch.from_numpy(ext(hand))

    def model_only() -> None:
        with torch.inference_mode():
            learner.strategy.scores(learner.net, x)

    out: dict[str, Any] = {
        "feature_size": int(x.shape[1]),
        "features_us": median_us(lambda: ext(hand), n),
        "inference_torch_us": median_us(model_only, n),
        "predict_us": median_us(lambda: learner.predict(hand), n),
        "classes": learner.num_classes,
    }
    out["inference_us"] = out["inference_torch_us"]
    out["inference_path"] = "torch"
    make_numpy = getattr(learner.strategy, "numpy_scorer", None)  # a NumPy twin of the model, if any
    scorer = make_numpy(learner.net) if callable(make_numpy) else None
    if scorer is not None:
        xn = x.numpy()
        out["inference_numpy_us"] = median_us(lambda: scorer(xn), n)
        out["inference_us"] = out["inference_numpy_us"]
        out["inference_path"] = "numpy"
    return out


class ExecutionTimes(Experiment):
    name = "timing"
    title = "Execution times (one CPU thread)"
    paper_ref = "Table 'Analysis of the execution time of the different components of the HAGIL framework'"
    roles = (ASL, PHOTOS)

    def measure(
        self, s: Settings, paths: dict[str, Path], progress: Progress | None = None
    ) -> dict[str, Any]:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            out: dict[str, Any] = {"torch_threads": 1}
            try:
                out["mediapipe"] = measure_mediapipe(paths[PHOTOS], 8 if s.quick else 200, progress)
            except (HagilError, ImportError, OSError) as exc:
                out["mediapipe"] = {"error": f"{type(exc).__name__}: {exc}"}
            learning, lrn, hand = measure_learning(
                paths[ASL], 5 if s.quick else 25, 1 if s.quick else 3, progress
            )
            out["learning"] = learning
            out["inference"] = measure_inference(lrn, hand, 300 if s.quick else 3000)
            return out
        finally:
            torch.set_num_threads(threads)

    def steps(self, s: Settings) -> int:
        return (8 if s.quick else 200) * 2 + (1 if s.quick else 3) * 2

    def render(self, ctx: RenderContext, variants: list[Any]) -> ExperimentOutput:
        m = ctx.measured
        mp_, lr, inf = m.get("mediapipe", {}), m["learning"], m["inference"]
        rows: list[list[Any]] = []
        if "error" in mp_:
            rows.append(
                ["MediaPipe landmark extraction", f"not measured ({mp_['error']})", PAPER["mediapipe_ms"]]
            )
        else:
            h, w = mp_["image_shape"][:2]
            rows += [
                [
                    f"MediaPipe landmark extraction, {w}x{h} photo (backend defaults: 50 % black padding)",
                    f"{mp_['detect_ms']:.1f} ms (p90 {mp_['detect_ms_p90']:.1f})",
                    PAPER["mediapipe_ms"],
                ],
                [
                    "MediaPipe on the photo centred in a 640x480 frame (no padding)",
                    f"{mp_['frame_640x480_detect_ms']:.1f} ms",
                    "—",
                ],
                [f"JPEG decode, {w}x{h}", f"{mp_['decode_ms']:.2f} ms", "—"],
            ]
        rows += [
            [
                f"Feature representation, one hand ({inf['feature_size']} values)",
                f"{inf['features_us']:.1f} µs",
                PAPER["features_us"],
            ],
            [
                f"Model inference, one hand (HagilNet + NEM, {inf['classes']} classes, "
                f"{inf['inference_path']})",
                f"{inf['inference_us']:.0f} µs",
                PAPER["inference_us"],
            ],
            ["`predict()` one hand (validation + features + inference)", f"{inf['predict_us']:.0f} µs", "—"],
            [
                f"Model training (HAGIL): class {lr['old_classes'] + 1} after {lr['old_classes']}, "
                f"{lr['epochs']} epochs ({lr['hagil_samples']} samples)",
                f"{lr['hagil_s']:.2f} s",
                PAPER["hagil_s"] + " (class 28 after 27)",
            ],
            [
                f"Model training (Joint): same step ({lr['joint_samples']} samples)",
                f"{lr['joint_s']:.2f} s",
                PAPER["joint_s"],
            ],
            ["Joint / HAGIL", f"{lr['ratio']:.1f}x", PAPER["ratio"] + "x"],
        ]
        if "error" not in mp_:
            total_ms = mp_["decode_ms"] + mp_["detect_ms"] + inf["predict_us"] / 1000
            rows.append(
                [
                    "Latency per photo (decode + MediaPipe + predict)",
                    f"{total_ms:.1f} ms = {1000 / total_ms:.0f} fps",
                    "37.5 ms = 26 fps",
                ]
            )
        body = table(["operation", "this machine", "paper"], rows)
        body += (
            f"\nLearning times are medians of {lr['repeats']} repeats (`{lr['dataset']}`, {lr['split']}); "
            f"MediaPipe medians over {mp_.get('images', 0)} photos of `{mp_.get('photo_dir', '?')}`"
            + (f" (hand found in {mp_['detection_rate']:.1%})" if "detection_rate" in mp_ else "")
            + ".\n"
        )
        headline = f"HAGIL {lr['hagil_s']:.2f} s vs Joint {lr['joint_s']:.2f} s ({lr['ratio']:.1f}x)"
        return write_outputs(self, ctx, [], body, [], extra_json={"measured": m}, headline=headline)
