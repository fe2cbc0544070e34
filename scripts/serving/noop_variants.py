"""The no-op gRPC server of `hagil bench service` with the service's own interceptors and limits added,
one at a time: what each costs before any of the project's Predict code runs.

Run from the repository root: .venv/bin/python scripts/serving/noop_variants.py plain ic max ic_max
(docs/RESULTS.md, section 13).
"""

import json
import signal
import sys
import threading
import time
from concurrent import futures
from pathlib import Path

import grpc
import numpy as np

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
from hagil_service.config import load_settings
from hagil_service.server.interceptors import default_interceptors


def serve(variant, port_file):
    settings = load_settings(None)
    resp = pb.PredictResponse(model_id="m", model_version=1)
    h = resp.hands.add()
    h.label = "a"
    h.score = 0.9
    for i in range(5):
        t = h.top_k.add()
        t.label = "abcde"[i]
        t.score = 0.1

    class Noop(pb_grpc.GestureServiceServicer):
        def Predict(self, request, context):
            return resp

    ic = default_interceptors(settings) if "ic" in variant else []
    if variant == "ic_nometrics":
        ic = ic[1:]
    kw = {"maximum_concurrent_rpcs": settings.limits.max_concurrent_rpcs} if "max" in variant else {}
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=settings.server.grpc_threads),
        interceptors=ic,
        options=[("grpc.so_reuseport", 0)],
        **kw,
    )
    pb_grpc.add_GestureServiceServicer_to_server(Noop(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    Path(port_file).write_text(json.dumps({"port": port}))
    print(variant, [type(i).__name__ for i in ic], settings.server.grpc_threads, flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    server.stop(0)


def main():
    import os
    import subprocess
    import tempfile

    from hagil_tools.cli import bench_service as BS

    z = np.load("../shared/datasets/massey_asl_mediapipe/landmarks.npz")
    lm = z["landmarks"][:200]
    payloads = [r.SerializeToString() for r in BS._landmark_requests(pb, lm, "m", 1)]
    for v in sys.argv[1:]:
        pf = f"{tempfile.gettempdir()}/hagil-noop-variant-{os.getpid()}-{v}.json"
        if os.path.exists(pf):
            os.remove(pf)
        p = subprocess.Popen([sys.executable, __file__, "serve", v, pf])
        while not os.path.exists(pf):
            time.sleep(0.05)
        time.sleep(0.3)
        target = f"127.0.0.1:{json.loads(Path(pf).read_text())['port']}"
        tp = BS._throughput(target, 16, 4, payloads, 5.0)
        print(v, round(tp["calls_per_s"]), flush=True)
        p.terminate()
        p.wait()


if __name__ == "__main__":
    if sys.argv[1] == "serve":
        serve(sys.argv[2], sys.argv[3])
    else:
        main()
