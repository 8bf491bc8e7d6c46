"""agent.tls and the link's TLS choices: an unusable CA file is a clear error, a CA file is
refused for a plain ws:// server, and a CA file is the only trust when given."""
from __future__ import annotations

import ssl

import pytest

from agent.link import Link
from agent.spool import Spool
from agent.tls import TlsConfigError, client_context
from tests.lab_tls import lab_ca_files


def test_a_lab_ca_file_is_the_only_trust(tmp_path):
    files = lab_ca_files(tmp_path, "127.0.0.1")
    context = client_context(files.ca_file)
    (ca,) = context.get_ca_certs()  # the system's store is not loaded beside it
    assert (("organizationName", "wimucal test lab"),) in ca["subject"]
    assert context.verify_mode == ssl.CERT_REQUIRED and context.check_hostname
    assert context.minimum_version == ssl.TLSVersion.TLSv1_2


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"not a certificate\n", "cannot be read as PEM certificates"),
])
def test_an_unusable_ca_file_says_what_was_expected(tmp_path, content, message):
    ca_file = tmp_path / "ca.pem"
    if content is not None:
        ca_file.write_bytes(content)
    with pytest.raises(TlsConfigError, match=message):
        client_context(ca_file)


def test_a_key_alone_is_no_ca(tmp_path):
    files = lab_ca_files(tmp_path, "127.0.0.1")
    with pytest.raises(TlsConfigError):
        client_context(files.keyfile)


def test_a_ca_file_for_a_plain_ws_server_is_refused(tmp_path):
    files = lab_ca_files(tmp_path, "127.0.0.1")
    with pytest.raises(TlsConfigError, match="plain ws://: give the server as https://"):
        Link("ws://127.0.0.1:9/agent/ws", "t" * 32, Spool(tmp_path / "spool"),
             on_command=lambda _: None, ca_file=files.ca_file)
