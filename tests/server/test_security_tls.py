"""TLS and mutual TLS with throwaway certificates: who can connect, with and without certificates."""

from __future__ import annotations

import grpc
import pytest
from hardening_helpers import hands, make_pki, running, settings

from hagil_client import (
    NO_RETRY,
    HagilClient,
    UnauthenticatedError,
    UnavailableError,
    bearer,
    tls_credentials,
)
from hagil_service.common.errors import InvalidInputError
from hagil_service.config.security import SecuritySettings, TlsSettings
from hagil_service.server.security.exposure import check_exposure
from hagil_service.server.security.tls import server_credentials

TOKEN = "tls-teach-token-0123456789"


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


def client(port: int, credentials=None, token: str | None = None) -> HagilClient:
    return HagilClient(
        f"localhost:{port}",
        retry=NO_RETRY,
        timeout=10,
        credentials=credentials,
        metadata=bearer(token) if token else (),
    )


def test_tls_server(tmp_path, pki):
    config = settings(
        tmp_path,
        security={
            "tls": {"cert_file": pki.server_cert, "key_file": pki.server_key},
            "tokens": [{"name": "t", "token": TOKEN, "roles": ["teach"]}],
        },
    )
    with running(config) as srv:
        with client(srv.port, tls_credentials(pki.ca), TOKEN) as good:
            assert good.add_class({"a": hands("a"), "b": hands("b")}).version == 1
            assert good.predict(landmarks=hands("b", 1, seed=9)).hands[0].label == "b"
        with client(srv.port, tls_credentials(pki.ca)) as no_token, pytest.raises(UnauthenticatedError):
            no_token.list_models()  # TLS alone does not authenticate
        with client(srv.port, token=TOKEN) as plaintext, pytest.raises(UnavailableError):
            plaintext.list_models()
        with (
            client(srv.port, tls_credentials(pki.other_ca), TOKEN) as untrusting,
            pytest.raises(UnavailableError),
        ):
            untrusting.list_models()  # the server's certificate does not chain to this CA


def test_mutual_tls(tmp_path, pki):
    tls = {"cert_file": pki.server_cert, "key_file": pki.server_key, "client_ca_file": pki.ca}
    with running(settings(tmp_path, security={"tls": tls})) as srv:
        with client(srv.port, tls_credentials(pki.ca, pki.client_cert, pki.client_key)) as robot:
            assert robot.add_class({"a": hands("a")}).version == 1
        with client(srv.port, tls_credentials(pki.ca)) as anonymous, pytest.raises(UnavailableError):
            anonymous.list_models()  # no client certificate: the handshake fails
        bad = tls_credentials(pki.ca, pki.server_cert, pki.server_key)  # not a client certificate
        with client(srv.port, bad) as wrong, pytest.raises(UnavailableError):
            wrong.list_models()
    # Required client certificates authenticate: the server may then listen beyond loopback.
    check_exposure("0.0.0.0", SecuritySettings(tls=TlsSettings(**tls)))


def test_tls_configuration_errors(tmp_path, pki):
    with pytest.raises(InvalidInputError, match="both cert_file and key_file"):
        settings(tmp_path, security={"tls": {"cert_file": pki.server_cert}})
    with pytest.raises(InvalidInputError, match="needs cert_file"):
        settings(tmp_path, security={"tls": {"client_ca_file": pki.ca}})
    missing = TlsSettings(cert_file=tmp_path / "nope.pem", key_file=pki.server_key)
    with pytest.raises(InvalidInputError, match="cannot read the certificate .*nope.pem"):
        server_credentials(missing)
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate")
    with pytest.raises(InvalidInputError, match="is not PEM"):
        server_credentials(TlsSettings(cert_file=junk, key_file=pki.server_key))
    assert server_credentials(TlsSettings()) is None
    assert isinstance(server_credentials(TlsSettings(cert_file=pki.server_cert, key_file=pki.server_key)),
                      grpc.ServerCredentials)  # fmt: skip
