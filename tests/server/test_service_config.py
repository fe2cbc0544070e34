"""Configuration: one YAML or TOML file, HAGIL_* variables over it, flags over both."""

from __future__ import annotations

import pytest

from hagil_service.common.errors import InvalidInputError
from hagil_service.config import load_settings


def test_defaults_need_no_file(monkeypatch):
    monkeypatch.delenv("HAGIL_CONFIG", raising=False)
    s = load_settings()
    assert (s.server.host, s.server.port) == ("127.0.0.1", 50051)
    assert str(s.storage.data_dir) == "data" and s.storage.kind == "sqlite"
    assert s.model_defaults.strategy == "auto" and s.model_defaults.backend.name == "mediapipe"
    assert (s.model_defaults.resolved().strategy, s.model_defaults.resolved().embedding) == ("ncm", "hand-v1")
    assert s.training.isolation == "process"


def test_precedence_file_then_env_then_flags(tmp_path, monkeypatch):
    cfg = tmp_path / "hagil.yaml"
    cfg.write_text("server: {host: 0.0.0.0, port: 6000, grpc_threads: 8}\nlimits: {max_queue_per_model: 3}\n")
    monkeypatch.setenv("HAGIL_SERVER__PORT", "7000")
    monkeypatch.setenv("HAGIL_MODEL_DEFAULTS__STRATEGY", "lwf")
    s = load_settings(cfg, server={"port": None, "grpc_threads": 4})
    assert s.server.host == "0.0.0.0"  # file
    assert s.server.port == 7000  # env over file; the unset flag (None) does not override
    assert s.server.grpc_threads == 4  # flag over file
    assert s.model_defaults.strategy == "lwf" and s.limits.max_queue_per_model == 3


def test_config_file_from_env_and_toml(tmp_path, monkeypatch):
    cfg = tmp_path / "hagil.toml"
    cfg.write_text('[storage]\ndata_dir = "/srv/hagil"\n[model_defaults.strategy_params]\nepochs_first = 5\n')
    monkeypatch.setenv("HAGIL_CONFIG", str(cfg))
    s = load_settings()
    assert str(s.storage.data_dir) == "/srv/hagil"
    assert s.model_defaults.strategy_params == {"epochs_first": 5}


def test_per_model_settings_merge_over_defaults(tmp_path):
    cfg = tmp_path / "hagil.yaml"
    cfg.write_text(
        "model_defaults: {strategy: icarl, strategy_params: {epochs_first: 5, lr: 0.01}}\n"
        "models:\n  arm: {strategy: lwf, strategy_params: {epochs_first: 7}, backend: {name: precomputed}}\n"
    )
    s = load_settings(cfg)
    arm = s.model_settings("arm")
    assert arm.strategy == "lwf" and arm.strategy_params == {"epochs_first": 7, "lr": 0.01}
    assert arm.backend.name == "precomputed"
    assert s.model_settings("other").strategy == "icarl"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("bogus: 1\n", "bogus: Extra inputs are not permitted"),
        ("server: {port: 70000}\n", "server.port"),
        ("models: {'bad id': {}}\n", "bad model id"),
        ("models: {arm: {stratgy: lwf}}\n", "stratgy"),
        ("server: [unclosed\n", "cannot read config file"),
    ],
)
def test_bad_config_names_the_problem(tmp_path, text, message):
    cfg = tmp_path / "hagil.yaml"
    cfg.write_text(text)
    with pytest.raises(InvalidInputError, match=message):
        load_settings(cfg)


def test_missing_or_unknown_file_type(tmp_path):
    with pytest.raises(InvalidInputError, match="not found"):
        load_settings(tmp_path / "nope.yaml")
    (tmp_path / "c.ini").write_text("")
    with pytest.raises(InvalidInputError, match=".yaml, .yml or .toml"):
        load_settings(tmp_path / "c.ini")
