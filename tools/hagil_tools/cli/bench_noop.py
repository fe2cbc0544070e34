"""The ceiling for `hagil bench service`: a GestureService that answers every Predict at once.

Built from the project's own proto, with the same thread pool and message limits as `hagil serve`
but no interceptors, no model and no conversion: each Predict gets a fixed response (the one the
real server gave to a request of the same size, so both send the same bytes back). What it costs
is what Python gRPC itself costs on this machine.

Run as ``python -m hagil_tools.cli.bench_noop PORT_FILE RESPONSES_FILE [PORT]``; it writes the
bound port to PORT_FILE and serves until SIGTERM. With PORT it binds that port with SO_REUSEPORT, so
several no-op processes share one port, as `hagil serve --workers N` does.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from concurrent import futures
from pathlib import Path


def serve(port_file: Path, responses_file: Path, shared_port: int | None = None) -> None:
    import grpc

    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
    from hagil_service.config import HagilSettings

    settings = HagilSettings()
    fixed = {
        int(values): pb.PredictResponse.FromString(bytes.fromhex(blob))
        for values, blob in json.loads(responses_file.read_text()).items()
    }
    fallback = next(iter(fixed.values()))

    class Noop(pb_grpc.GestureServiceServicer):
        def Predict(self, request: pb.PredictRequest, context: grpc.ServicerContext) -> pb.PredictResponse:
            return fixed.get(len(request.landmarks.values), fallback)

    lim = settings.limits
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=settings.server.grpc_threads, thread_name_prefix="noop-rpc"),
        options=[
            ("grpc.max_receive_message_length", lim.max_message_bytes),
            ("grpc.max_send_message_length", lim.max_message_bytes),
            ("grpc.so_reuseport", 0 if shared_port is None else 1),
        ],
    )
    pb_grpc.add_GestureServiceServicer_to_server(Noop(), server)
    port = server.add_insecure_port(f"127.0.0.1:{shared_port or 0}")
    server.start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    partial = port_file.with_suffix(".partial")
    partial.write_text(json.dumps({"port": port}))
    partial.replace(port_file)  # the bench polls for the file: it must never see half of it
    stop.wait()
    server.stop(1).wait()


if __name__ == "__main__":
    serve(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else None)
