"""docker-compose.yml, the Dockerfile, Prometheus' config and alerts, and the Grafana dashboard.

No Docker engine runs here, so the compose stack itself is never started. What can be checked is:
the files parse and agree with each other (ports, mounts, data source uid), `docker-compose config`
and `promtool check config|rules|metrics` accept them when those tools are installed, the dashboard
only names metrics the service exports, and, with Debian's `prometheus` binary, a real Prometheus
scraping a real `hagil serve` answers every dashboard query and loads every alert rule.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml
from prometheus_client import REGISTRY, generate_latest
from prometheus_client.core import CollectorRegistry
from service_helpers import ServerProcess, landmarks, requires_landmarks, write_config

from hagil_service.api.types import ModelSummary
from hagil_service.observability import metrics
from hagil_service.observability.metrics import ManagerCollector
from hagil_tools.bench.ports import free_port as _free_port

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "Dockerfile"
PROMETHEUS_YML = REPO / "deploy" / "prometheus" / "prometheus.yml"
ALERTS_YML = REPO / "deploy" / "prometheus" / "alerts.yml"
GRAFANA = REPO / "deploy" / "grafana"
DASHBOARD = GRAFANA / "dashboards" / "hagil-service.json"
PROMTOOL = shutil.which("promtool")
PROMETHEUS = shutil.which("prometheus")
needs_promtool = pytest.mark.skipif(PROMTOOL is None, reason="promtool not installed (Debian: prometheus)")
GRAFANA_VARS = {"$__rate_interval": "30s", "$__range": "5m", "$model_id": ".*", "$rpc": ".*"}


def compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())


def dashboard_exprs() -> list[str]:
    dash = json.loads(DASHBOARD.read_text())
    exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
    exprs += [v["query"]["query"] for v in dash["templating"]["list"]]
    return exprs


def promql(expr: str) -> str:
    for var, val in GRAFANA_VARS.items():
        expr = expr.replace(var, val)
    return expr


class _FakeManager:
    """Just enough of a ModelManager for ManagerCollector: one model, not loaded."""

    ready = True

    def list_models(self) -> list[ModelSummary]:
        return [ModelSummary("robot-1", 2, 2, ["a", "b"], "icarl", "mediapipe", time.time(), 1)]

    def serving(self, model_id: str) -> Any:
        raise LookupError(model_id)


def exported_names() -> set[str]:
    """Every sample name the service can export: its registry's families plus the per-model ones."""
    reg = CollectorRegistry()
    reg.register(ManagerCollector(_FakeManager()))  # type: ignore[arg-type]
    families = list(REGISTRY.collect()) + list(reg.collect())
    suffixes = {"counter": ["_total"], "histogram": ["_bucket", "_count", "_sum"], "info": ["_info"]}
    names = set()
    for fam in families:
        if fam.name.startswith("hagil_"):
            names.update(fam.name + s for s in suffixes.get(fam.type, [""]))
    return names


# ----- compose and Dockerfile ---------------------------------------------------------------------
def test_compose_wires_service_prometheus_grafana_and_rerun() -> None:
    c = compose()
    services = c["services"]
    assert set(services) == {"hagil", "hagil-2", "postgres", "prometheus", "grafana", "rerun"}
    for name, svc in services.items():
        for volume in svc.get("volumes", []):
            source = volume.split(":")[0]
            if source.startswith("./"):
                assert (REPO / source).exists(), f"{name} mounts missing {source}"
    # the service serves /metrics where Prometheus scrapes it
    port = services["hagil"]["environment"]["HAGIL_OBSERVABILITY__METRICS_PORT"]
    assert f"127.0.0.1:{port}:{port}" in services["hagil"]["ports"]  # published on the host's loopback only
    jobs = yaml.safe_load(PROMETHEUS_YML.read_text())["scrape_configs"]
    targets = [t for job in jobs for s in job["static_configs"] for t in s["targets"]]
    # a target label must not shadow a label of the metrics (it would be renamed exported_<name>)
    shadowed = {"service", "rpc", "code", "model_id", "strategy", "backend", "outcome", "source"}
    assert not {k for job in jobs for s in job["static_configs"] for k in s.get("labels", {})} & shadowed
    assert f"hagil:{port}" in targets and f"hagil-2:{port}" in targets  # both replicas
    assert services["hagil"]["build"] == "."
    # Grafana's dashboard provider reads the folder the dashboards are mounted at
    provider = yaml.safe_load((GRAFANA / "provisioning" / "dashboards" / "hagil.yml").read_text())
    mounts = dict(v.split(":")[:2] for v in services["grafana"]["volumes"] if v.startswith("./"))
    assert mounts["./deploy/grafana/dashboards"] == provider["providers"][0]["options"]["path"]
    assert mounts["./deploy/grafana/provisioning"] == "/etc/grafana/provisioning"
    # the Rerun viewer is optional, and the service knows where it is when asked to connect
    assert services["rerun"]["profiles"] == ["rerun"]
    assert "rerun:9876" in services["hagil"]["environment"]["HAGIL_OBSERVABILITY__RERUN__URL"]
    assert services["hagil"]["environment"]["HAGIL_OBSERVABILITY__RERUN__MODE"] == "${HAGIL_RERUN_MODE:-off}"


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed")
def test_docker_compose_accepts_the_file() -> None:
    cmd = ["docker-compose", "-f", str(COMPOSE), "--profile", "rerun", "config", "-q"]
    env = {k: v for k, v in os.environ.items() if k != "HAGIL_TOKEN"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO, env=env)
    assert done.returncode != 0 and "HAGIL_TOKEN" in done.stderr  # the token is mandatory
    done = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
        env={**env, "HAGIL_TOKEN": "compose-test-token-0123456789"},
    )
    assert done.returncode == 0, done.stderr


def _compose_env(token: str) -> dict[str, str]:
    """The service's environment as compose resolves it (``${X:-default}``, ``${X:?error}``)."""
    env = {}
    for key, value in compose()["services"]["hagil"]["environment"].items():
        value = re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: m.group(2), str(value))
        env[key] = re.sub(r"\$\{HAGIL_TOKEN:\?[^}]*\}", token, value)
    return env


def test_compose_environment_is_a_config_the_server_accepts(monkeypatch: pytest.MonkeyPatch) -> None:
    from hagil_service.config import load_settings
    from hagil_service.server.security.auth import auth_interceptor
    from hagil_service.server.security.exposure import check_exposure

    for key, value in _compose_env("compose-test-token-0123456789").items():
        monkeypatch.setenv(key, value)
    settings = load_settings(None)
    assert settings.server.host == "0.0.0.0" and settings.observability.metrics_port == 9464
    assert settings.observability.rerun.mode == "off"
    check_exposure(settings.server.host, settings.security)  # authenticated: allowed off loopback
    assert auth_interceptor(settings) is not None


def test_dockerfile_installs_cpu_torch_and_one_opencv() -> None:
    text = DOCKERFILE.read_text()
    steps = re.sub(r"\\\n\s*", " ", text)  # join continued lines
    assert re.search(r"pip install --index-url https://download\.pytorch\.org/whl/cpu", steps)
    assert "torch==$(sed -n 's/^torch==//p' constraints.txt)" in steps  # the pin of constraints.txt
    assert re.search(r"^torch==\d", (REPO / "constraints.txt").read_text(), re.M)
    assert "pip install -c constraints.txt ." in steps
    # scripts/install.sh's OpenCV handling, in the same order
    install_sh = (REPO / "scripts" / "install.sh").read_text()
    for needle in ("uninstall", "opencv-contrib-python opencv-python", "--force-reinstall --no-deps"):
        assert needle in install_sh and needle in steps, needle
    assert steps.index("opencv-contrib-python opencv-python") < steps.index("--force-reinstall")
    for line in re.findall(r"^COPY (\S+) ", text, re.M):
        assert (REPO / line).exists(), f"COPY of missing {line}"
    assert re.search(r"^EXPOSE 50051 9464$", text, re.M)
    assert "HAGIL_OBSERVABILITY__METRICS_PORT=9464" in steps
    assert '"token_env": "HAGIL_TOKEN"' in steps  # 0.0.0.0 needs authentication
    assert re.search(r'^CMD \["hagil", "serve"\]$', text, re.M)
    ignored = (REPO / ".dockerignore").read_text().split()
    assert ".venv" in ignored and "data" in ignored


# ----- Prometheus ------------------------------------------------------------------------------------
@needs_promtool
def test_promtool_accepts_config_and_alert_rules() -> None:
    for cmd in (["check", "config", str(PROMETHEUS_YML)], ["check", "rules", str(ALERTS_YML)]):
        done = subprocess.run([PROMTOOL, *cmd], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr


@needs_promtool
def test_exposition_passes_promtool_lint() -> None:
    """Names, units and suffixes as `promtool check metrics` (Prometheus' own linter) wants them."""
    metrics.RPC_REQUESTS.labels("lint", "Lint", "OK").inc()
    metrics.RPC_DURATION.labels("lint", "Lint", "OK").observe(0.01)
    metrics.JOB_DURATION.labels("icarl", "succeeded").observe(3.0)
    reg = CollectorRegistry()
    reg.register(ManagerCollector(_FakeManager()))  # type: ignore[arg-type]
    text = generate_latest(REGISTRY) + generate_latest(reg)
    done = subprocess.run([PROMTOOL, "check", "metrics"], input=text, capture_output=True, timeout=60)
    assert done.returncode == 0, (done.stdout + done.stderr).decode()


# ----- Grafana ---------------------------------------------------------------------------------------
def test_dashboard_queries_only_exported_metrics() -> None:
    dash = json.loads(DASHBOARD.read_text())
    source = yaml.safe_load((GRAFANA / "provisioning" / "datasources" / "prometheus.yml").read_text())
    uid = source["datasources"][0]["uid"]
    assert source["datasources"][0]["url"] == "http://prometheus:9090"
    assert len({p["id"] for p in dash["panels"]}) == len(dash["panels"])
    for p in dash["panels"]:
        if p["type"] != "row":
            assert p["datasource"]["uid"] == uid, p["title"]
            assert p["targets"], p["title"]
    names = exported_names()
    exprs = dashboard_exprs()
    used = {m for e in exprs for m in re.findall(r"\bhagil_[a-z0-9_]+", e)}
    assert used and used <= names, sorted(used - names)
    # what the issue asks of the dashboard: request rate, latency quantiles, errors, training jobs,
    # accuracy and version per model
    joined = "\n".join(exprs)
    for needle in (
        "rate(hagil_rpc_requests_total",
        "histogram_quantile(0.99, sum by (le) (rate(hagil_rpc_duration_seconds_bucket",
        'code!="OK"',
        "hagil_training_jobs_completed_total",
        "hagil_model_accuracy_ratio",
        "hagil_model_version",
    ):
        assert needle in joined, needle


@needs_promtool
def test_dashboard_queries_are_valid_promql(tmp_path: Path) -> None:
    """Each query as a recording rule: `promtool check rules` parses its PromQL."""
    rules = {
        "groups": [
            {"name": "dashboard", "rules": [{"record": f"dashboard:q{i}", "expr": promql(e)} for i, e in
                                            enumerate(dashboard_exprs()) if not e.startswith("label_values")]}
        ]
    }  # fmt: skip
    path = tmp_path / "dashboard-rules.yml"
    path.write_text(yaml.safe_dump(rules))
    done = subprocess.run([PROMTOOL, "check", "rules", str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr


# ----- a real Prometheus against a real server ----------------------------------------------------------
def _query(base: str, path: str, **params: str) -> Any:
    url = f"{base}{path}?{urllib.parse.urlencode(params)}" if params else f"{base}{path}"
    with urllib.request.urlopen(url, timeout=10) as resp:
        body = json.loads(resp.read())
    assert body["status"] == "success", body
    return body["data"]


@requires_landmarks
@pytest.mark.skipif(PROMETHEUS is None, reason="prometheus not installed (Debian: prometheus)")
def test_real_prometheus_scrapes_the_server_and_answers_the_dashboard(tmp_path: Path) -> None:
    from hagil_client import HagilClient

    cfg = write_config(
        tmp_path / "hagil.yaml",
        {
            "storage": {"data_dir": str(tmp_path / "data")},
            "training": {"isolation": "thread"},
            "model_defaults": {"strategy_params": {"epochs_first": 6, "epochs_incremental": 3}},
            "observability": {"metrics_port": 0},
        },
    )
    server = ServerProcess(cfg, tmp_path / "server.log").start()
    prom: subprocess.Popen[bytes] | None = None
    try:
        mport = json.loads(server.port_file.read_text())["metrics_port"]
        # the repository's prometheus.yml, with the compose host name replaced by this server
        conf = yaml.safe_load(PROMETHEUS_YML.read_text())
        conf["global"]["scrape_interval"] = conf["global"]["evaluation_interval"] = "1s"
        conf["scrape_configs"][0]["static_configs"][0]["targets"] = [f"127.0.0.1:{mport}"]
        conf["scrape_configs"] = conf["scrape_configs"][:1]
        (tmp_path / "prom").mkdir()
        (tmp_path / "prom" / "prometheus.yml").write_text(yaml.safe_dump(conf))
        shutil.copy(ALERTS_YML, tmp_path / "prom" / "alerts.yml")
        pport = _free_port()
        base = f"http://127.0.0.1:{pport}"
        with (tmp_path / "prometheus.log").open("wb") as log:
            prom = subprocess.Popen(
                [PROMETHEUS, f"--config.file={tmp_path / 'prom' / 'prometheus.yml'}",
                 f"--storage.tsdb.path={tmp_path / 'tsdb'}", f"--web.listen-address=127.0.0.1:{pport}"],
                stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
        with HagilClient(server.target) as c:
            c.wait_until_serving()
            c.add_class({"a": landmarks("a"), "b": landmarks("b")})
            c.add_class({"c": landmarks("c")})
            deadline = time.monotonic() + 60
            up: list[Any] = []
            while time.monotonic() < deadline:  # keep traffic flowing over several scrapes
                for _ in range(20):
                    c.predict(landmarks=landmarks("a", (3,), 1))
                c.evaluate({"a": landmarks("a", (3,), 5), "b": landmarks("b", (3,), 5)})
                time.sleep(0.5)
                try:
                    up = _query(base, "/api/v1/query", query='up{job="hagil"} == 1')["result"]
                    rate = _query(base, "/api/v1/query", query=promql(dashboard_exprs()[0]))["result"]
                except OSError:
                    continue  # Prometheus still starting
                if up and rate:
                    break
            assert up, (tmp_path / "prometheus.log").read_text()[-2000:]
        results = {}
        for expr in dashboard_exprs():
            q = promql(expr)
            if q.startswith("label_values("):  # a Grafana function: the series it lists must exist
                q = re.sub(r"label_values\((.*), (\w+)\)$", r"count by (\2) (\1)", q)
            results[expr] = _query(base, "/api/v1/query", query=q)["result"]
        for needle in (
            "hagil_rpc_requests_total",
            "rpc_duration_seconds_bucket",
            "hagil_model_version",
            "hagil_model_accuracy_ratio",
            "hagil_training_jobs_started",
            "hagil_inference_seconds",
        ):
            assert any(r for e, r in results.items() if needle in e), needle
        rules = _query(base, "/api/v1/rules")["groups"]
        loaded = [r for g in rules for r in g["rules"]]
        assert len(loaded) == 5 and all(r["health"] in ("ok", "unknown") for r in loaded), loaded
    finally:
        if prom is not None:
            prom.terminate()
            prom.wait(30)
        server.stop()
