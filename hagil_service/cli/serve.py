"""`hagil serve`: run the gRPC server until SIGTERM or Ctrl-C, then drain and stop cleanly."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
from pathlib import Path

from hagil_service.cli.argtypes import int_at_least


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the gRPC service (Predict, AddClass, Evaluate, registry)",
        description="Serve GestureService on HOST:PORT. Defaults: 127.0.0.1:50051, registry in ./data, "
        "iCaRL, MediaPipe, Prometheus /metrics on 127.0.0.1:9464 (--metrics-port off: none). "
        "Settings come from --config (YAML or TOML), HAGIL_* variables and these flags.",
    )
    p.add_argument("--config", type=Path, help="YAML or TOML config file (default: $HAGIL_CONFIG)")
    p.add_argument("--host", help="listen address (config: server.host)")
    p.add_argument("--port", type=int, help="listen port, 0 for any free one (config: server.port)")
    p.add_argument("--data-dir", type=Path, help="registry directory (config: storage.data_dir)")
    p.add_argument("--port-file", type=Path, help="once serving, write {host, port, pid} as JSON here")
    p.add_argument("--log-level", help="DEBUG, INFO, WARNING (config: log_level)")
    p.add_argument(
        "--console-port", type=int_at_least(0, 65535), metavar="PORT",
        help="serve the web console and the HTTP/JSON API on this port, on the --host address (0: any "
        "free port); off by default (config: server.console_port, server.console_host; docs/CONSOLE.md)",
    )  # fmt: skip
    p.add_argument(
        "--workers", type=int_at_least(1, 64), metavar="N",
        help="serving processes sharing the port (SO_REUSEPORT, Linux), for more cores: each loads the "
        "models and follows the registry; worker i serves /metrics on the metrics port + i "
        "(config: server.workers, default 1)",
    )  # fmt: skip
    p.add_argument("--worker-index", type=int, help=argparse.SUPPRESS)  # set by the supervisor
    p.add_argument(
        "--allow-insecure-no-auth",
        action="store_true",
        default=None,
        help="listen on a non-loopback address without tokens or mutual TLS (anyone on the network may "
        "teach); config: security.allow_insecure_no_auth. See docs/SECURITY.md",
    )
    o = p.add_argument_group("observability")
    o.add_argument(
        "--metrics-port", type=_metrics_port, metavar="PORT|off",
        help="Prometheus /metrics port, on by default: 9464 on the --host address; 0 for any free port, "
        "off for none (config: observability.metrics_port)",
    )  # fmt: skip
    r = o.add_mutually_exclusive_group()
    r.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="record to a Rerun file")
    r.add_argument(
        "--rerun-connect", metavar="URL", help="stream to a Rerun viewer, rerun+http://HOST:9876/proxy"
    )
    r.add_argument("--rerun-serve", action="store_true", help="serve the Rerun web viewer (port 9090)")
    o.add_argument("--rerun-sample-every", type=int, help="log every Nth prediction (default 10)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hagil_service.config import load_settings

    settings = load_settings(
        args.config,
        server={
            "host": args.host,
            "port": args.port,
            "workers": args.workers,
            "console_port": args.console_port,
        },
        storage={"data_dir": args.data_dir},
        log_level=args.log_level,
        observability={"metrics_port": args.metrics_port, "rerun": _rerun_overrides(args)},
        security={"allow_insecure_no_auth": args.allow_insecure_no_auth},
    )
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    from hagil_service.server.security.exposure import check_exposure
    from hagil_service.server.server import HagilServer

    check_exposure(settings.server.host, settings.security)  # refuse before the registry is created
    if settings.server.workers > 1 and args.worker_index is None:
        from hagil_service.cli.serve_workers import run_supervisor

        return run_supervisor(settings, args)

    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        logging.getLogger("hagil.server").info("received %s", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    supervisor_gone = lambda: False  # noqa: E731
    if args.worker_index is not None:  # a worker of `serve --workers`: exit when its supervisor dies
        from hagil_service.cli.serve_workers import follow_supervisor

        supervisor_gone = follow_supervisor()
    server = HagilServer(settings)
    console = None
    if settings.server.console_port is not None and not args.worker_index:  # worker 0 serves it
        from hagil_service.server.console.service import ConsoleService

        console = ConsoleService(server)
    try:
        port = server.start()
        console_port = console.start() if console is not None else None
        if args.port_file:
            metrics = server.observability.metrics_port
            _write_port_file(args.port_file, settings.server.host, port, metrics, console_port)
        while not stop.wait(0.5):
            if supervisor_gone():
                logging.getLogger("hagil.server").warning("the supervisor is gone; stopping this worker")
                break
    finally:
        if console is not None:
            console.stop()
        server.stop()
    return 0


def _metrics_port(text: str) -> int | str:
    from hagil_service.config import METRICS_OFF

    if text.strip().lower() in METRICS_OFF:
        return "off"
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number or 'off', got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {port}")
    return port


def _rerun_overrides(args: argparse.Namespace) -> dict[str, object]:
    out: dict[str, object] = {"sample_every": args.rerun_sample_every}
    if args.rerun_save:
        out.update(mode="save", path=args.rerun_save)
    elif args.rerun_connect:
        out.update(mode="connect", url=args.rerun_connect)
    elif args.rerun_serve:
        out["mode"] = "serve"
    return out


def _write_port_file(
    path: Path, host: str, port: int, metrics_port: int | None = None, console_port: int | None = None
) -> None:
    tmp = path.with_name(path.name + ".tmp")
    info: dict[str, object] = {"host": host, "port": port, "pid": os.getpid()}
    if metrics_port is not None:
        info["metrics_port"] = metrics_port
    if console_port is not None:
        info["console_port"] = console_port
    tmp.write_text(json.dumps(info))
    os.replace(tmp, path)
