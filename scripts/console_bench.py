"""Predict over the console's JSON API and over gRPC, side by side on loopback, in one run.

    python scripts/console_bench.py [--rounds 200] [--json out.json]

Starts `hagil serve --console-port 0` in a child process (its own GIL, as in production), teaches
three gestures from Massey photos of persons 1-2 over gRPC, then asks the same request alternately
over both transports (so load on the machine hits both alike): a 320x240 JPEG frame (image path:
decode + landmarks + scoring) and one landmark row (model path only). Prints p50 / p90 per transport
and the ratio JSON p50 / gRPC p50. The JSON client keeps one HTTP/1.1 connection open, as a page does.
"""

from __future__ import annotations

import argparse
import base64
import http.client
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import grpc

REPO = Path(__file__).resolve().parents[1]
PHOTOS = REPO.parent / "shared" / "datasets" / "massey_asl_photos"
sys.path.insert(0, str(REPO / "tests"))


def start_server(tmp: Path) -> tuple[subprocess.Popen[bytes], dict[str, int]]:
    port_file = tmp / "port.json"
    env = {**os.environ, "HAGIL_OBSERVABILITY__METRICS_PORT": "off", "HAGIL_NATIVE_LOGS": "1"}
    cmd = [sys.executable, "-m", "hagil_service.cli.main", "serve", "--port", "0", "--console-port", "0",
           "--data-dir", str(tmp / "data"), "--port-file", str(port_file),
           "--log-level", "WARNING"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    while not port_file.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise SystemExit("hagil serve did not start")
        time.sleep(0.1)
    return proc, json.loads(port_file.read_text())


def frame_jpeg(path: Path) -> bytes:
    from console_helpers import frame_of

    ok, data = cv2.imencode(".jpg", frame_of(path), [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return data.tobytes()


def percentile(xs: list[float], q: float) -> float:
    return sorted(xs)[min(len(xs) - 1, int(q * len(xs)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=200)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    from hagil_client import HagilClient
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

    with tempfile.TemporaryDirectory() as tmp_name:
        proc, ports = start_server(Path(tmp_name))
        try:
            target = f"127.0.0.1:{ports['port']}"
            photos = {c: sorted((PHOTOS / c).glob("hand[12]_*"))[:15] for c in ("a", "b", "l")}
            with HagilClient(target, timeout=300) as client:
                client.add_class({c: [p.read_bytes() for p in ps] for c, ps in photos.items()})
            image = frame_jpeg(sorted((PHOTOS / "a").glob("hand5_*"))[0])
            channel = grpc.insecure_channel(target)
            stub = pb_grpc.GestureServiceStub(channel)
            img_req = pb.PredictRequest(images=[pb.ImageInput(data=image)])
            row = stub.Predict(img_req, timeout=60).hands[0].landmarks
            lm_req = pb.PredictRequest(landmarks=row)
            conn = http.client.HTTPConnection("127.0.0.1", ports["console_port"], timeout=60)
            headers = {"Content-Type": "application/json", "X-Hagil-CSRF": "1"}
            bodies = {
                "image": json.dumps({"images": [{"data": base64.b64encode(image).decode()}]}),
                "landmarks": json.dumps({"landmarks": {"dims": 3, "values": list(row.values)}}),
            }
            grpc_reqs = {"image": img_req, "landmarks": lm_req}
            out: dict[str, dict[str, float]] = {}
            for kind in ("image", "landmarks"):
                times: dict[str, list[float]] = {"grpc": [], "json": []}
                for i in range(args.rounds + 10):
                    t = time.perf_counter()
                    stub.Predict(grpc_reqs[kind], timeout=60)
                    g = time.perf_counter() - t
                    t = time.perf_counter()
                    conn.request("POST", "/v1/Predict", bodies[kind], headers)
                    resp = conn.getresponse()
                    payload = resp.read()
                    j = time.perf_counter() - t
                    assert resp.status == 200, payload[:200]
                    if i >= 10:  # warm-up
                        times["grpc"].append(g * 1000)
                        times["json"].append(j * 1000)
                fig = {
                    f"{t}_p{q}": round(percentile(v, q / 100), 2) for t, v in times.items() for q in (50, 90)
                }
                fig["ratio_p50"] = round(
                    statistics.median(times["json"]) / statistics.median(times["grpc"]), 2
                )
                out[kind] = fig
                print(f"Predict ({kind}), {args.rounds} rounds, ms:", json.dumps(fig))
            out["load_average"] = dict(zip(("1min", "5min", "15min"), os.getloadavg(), strict=True))
            print("load average:", os.getloadavg())
            if args.json:
                args.json.write_text(json.dumps(out, indent=1))
        finally:
            proc.terminate()
            proc.wait(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
