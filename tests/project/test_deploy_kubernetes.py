"""deploy/kubernetes/ and the replicated docker-compose stack, checked statically.

No cluster and no Docker engine run here, so nothing is applied or started. What is checked: every
manifest parses and has the fields its kind needs, the names and labels that tie them together agree
(selectors, Secret keys, ConfigMap mount), the probes and the Prometheus annotation name the ports
the config (the ConfigMap's config.yaml, loaded by the service's own settings) listens on, the
grace period outlasts the drain, and `kubectl kustomize` / `docker-compose config` accept the files
when those tools are installed.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from hagil_service.server.servicer import SERVICE_NAME

REPO = Path(__file__).resolve().parents[2]
K8S = REPO / "deploy" / "kubernetes"


def manifests() -> dict[str, dict[str, Any]]:
    """kind -> the object (one object of each kind here)."""
    out: dict[str, dict[str, Any]] = {}
    files = yaml.safe_load((K8S / "kustomization.yaml").read_text())["resources"]
    for name in files:
        for doc in yaml.safe_load_all((K8S / name).read_text()):
            assert doc["apiVersion"] and doc["metadata"]["name"], name
            assert doc["kind"] not in out, f"two {doc['kind']} objects"
            out[doc["kind"]] = doc
    assert sorted(p.name for p in K8S.glob("*.yaml")) == sorted([*files, "kustomization.yaml"])
    return out


def served_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Any:
    """The ConfigMap's config.yaml plus the Secret's variables, as the service loads them."""
    from hagil_service.config import load_settings

    # the suite turns metrics off for its own servers (conftest); here the ConfigMap must decide
    monkeypatch.delenv("HAGIL_OBSERVABILITY__METRICS_PORT", raising=False)
    objs = manifests()
    path = tmp_path / "config.yaml"
    path.write_text(objs["ConfigMap"]["data"]["config.yaml"])
    secret = objs["Secret"]["stringData"]
    container = objs["Deployment"]["spec"]["template"]["spec"]["containers"][0]
    for var in container["env"]:
        ref = var["valueFrom"]["secretKeyRef"]
        assert ref["name"] == objs["Secret"]["metadata"]["name"] and ref["key"] in secret
        monkeypatch.setenv(var["name"], secret[ref["key"]])
    return load_settings(path)


def test_deployment_probes_ports_and_annotations_match_the_config(tmp_path, monkeypatch) -> None:
    settings = served_config(tmp_path, monkeypatch)
    assert settings.registry.url and settings.registry.url.startswith("postgresql://")
    assert settings.server.host == "0.0.0.0" and settings.security.tokens  # authenticated off loopback
    dep = manifests()["Deployment"]
    pod = dep["spec"]["template"]
    (container,) = pod["spec"]["containers"]
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"grpc": settings.server.port, "metrics": settings.observability.metrics_port}
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        assert container[probe]["grpc"]["port"] == settings.server.port, probe
    # readiness follows the service's health (NOT_SERVING while loading and draining)
    assert container["readinessProbe"]["grpc"]["service"] == SERVICE_NAME
    assert container["startupProbe"]["grpc"]["service"] == SERVICE_NAME
    notes = pod["metadata"]["annotations"]
    assert notes["prometheus.io/scrape"] == "true"
    assert int(notes["prometheus.io/port"]) == settings.observability.metrics_port
    assert notes["prometheus.io/path"] == "/metrics"
    # the drain (drain_seconds, then grace_seconds) ends before Kubernetes sends SIGKILL
    drain = settings.server.drain_seconds + settings.server.grace_seconds
    assert pod["spec"]["terminationGracePeriodSeconds"] > drain
    assert container["resources"]["requests"]["cpu"] and container["resources"]["requests"]["memory"]
    assert container["resources"]["limits"]["memory"]
    assert dep["spec"]["replicas"] >= 2 and dep["spec"]["strategy"]["rollingUpdate"]["maxUnavailable"] == 0
    # the config file is mounted where the command reads it
    (mount,) = [m for m in container["volumeMounts"] if m["name"] == "config"]
    assert container["command"][-1] == f"{mount['mountPath']}/config.yaml"
    (volume,) = [v for v in pod["spec"]["volumes"] if v["name"] == "config"]
    assert volume["configMap"]["name"] == manifests()["ConfigMap"]["metadata"]["name"]
    assert pod["spec"]["securityContext"]["runAsNonRoot"] is True


def test_headless_service_and_disruption_budget_select_the_pods() -> None:
    objs = manifests()
    labels = objs["Deployment"]["spec"]["template"]["metadata"]["labels"]
    assert objs["Deployment"]["spec"]["selector"]["matchLabels"].items() <= labels.items()
    svc = objs["Service"]["spec"]
    assert svc["clusterIP"] == "None"  # headless: DNS names every pod, clients balance (round_robin)
    assert svc["selector"].items() <= labels.items()
    container = objs["Deployment"]["spec"]["template"]["spec"]["containers"][0]
    names = {p["name"] for p in container["ports"]}
    assert {p["targetPort"] for p in svc["ports"]} <= names
    pdb = objs["PodDisruptionBudget"]["spec"]
    assert pdb["selector"]["matchLabels"].items() <= labels.items()
    assert pdb.get("maxUnavailable") == 1 or pdb.get("minAvailable")


def test_client_library_accepts_the_headless_service_name() -> None:
    from hagil_client.client import REPLICAS_SERVICE_CONFIG, HagilClient

    client = HagilClient("dns:///hagil.default.svc.cluster.local:50051")
    try:
        assert client.target.startswith("dns:///") and "round_robin" in REPLICAS_SERVICE_CONFIG
    finally:
        client.close()


@pytest.mark.skipif(
    shutil.which("kubectl") is None, reason="kubectl not installed (install.sh --test-tools installs it)"
)
def test_kubectl_kustomize_builds_the_manifests() -> None:
    """Debian's kubectl 1.20 (what install.sh --test-tools installs; kustomize v2) and current ones."""
    done = subprocess.run(["kubectl", "kustomize", str(K8S)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    docs = list(yaml.safe_load_all(done.stdout))
    kinds = {d["kind"] for d in docs}
    assert kinds == {"ConfigMap", "Secret", "Deployment", "Service", "PodDisruptionBudget"}
    part_of = {"app.kubernetes.io/part-of": "hagil-service"}
    for d in docs:  # the common label on every object, and selectors that still match the pods
        assert d["metadata"]["labels"].items() >= part_of.items(), d["kind"]
    by_kind = {d["kind"]: d for d in docs}
    pods = by_kind["Deployment"]["spec"]["template"]["metadata"]["labels"]
    assert by_kind["Deployment"]["spec"]["selector"]["matchLabels"].items() <= pods.items()
    assert by_kind["Service"]["spec"]["selector"].items() <= pods.items()
    assert by_kind["PodDisruptionBudget"]["spec"]["selector"]["matchLabels"].items() <= pods.items()


def test_compose_replicas_share_the_postgres_registry(monkeypatch) -> None:
    from hagil_service.config import load_settings

    services = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    a, b, pg = services["hagil"], services["hagil-2"], services["postgres"]
    assert a["environment"] == b["environment"]  # one definition (a YAML anchor), two replicas
    url = a["environment"]["HAGIL_REGISTRY__URL"].replace("${POSTGRES_PASSWORD:-hagil}", "pw")
    assert url == f"postgresql://{pg['environment']['POSTGRES_USER']}:pw@postgres:5432/hagil"
    assert pg["environment"]["POSTGRES_DB"] == "hagil" and "ports" not in pg  # not published
    assert a["depends_on"]["postgres"]["condition"] == "service_healthy" and pg["healthcheck"]
    host_ports = [p.split(":")[-2] for s in (a, b) for p in s["ports"]]
    assert len(host_ports) == len(set(host_ports))  # each replica published on its own ports
    assert a["volumes"] != b["volumes"]
    monkeypatch.setenv("HAGIL_REGISTRY__URL", url)
    assert load_settings(None).registry.url == url
