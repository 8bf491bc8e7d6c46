"""How the agent checks the server it talks to over wss:// (TLS).

The server's certificate is verified, always: against the system's store (Debian's
/etc/ssl/certs, or $SSL_CERT_FILE), or, given a lab CA file, against that CA alone, so a
certificate some other CA signed for the same name is refused too. The certificate must name
the host in --server. There is no option to skip the check and the agent never falls back
to ws:// on a failure: a certificate that fails verification ends the agent with a message
(agent.link) instead, because a token sent to an unverified server is a token given away.
"""
from __future__ import annotations

import ssl
from pathlib import Path


class TlsConfigError(ValueError):
    """The CA file cannot be used; the message says what was expected."""


def client_context(ca_file: Path | None) -> ssl.SSLContext:
    """A context that verifies the server's certificate and host name (TLS 1.2 or later)."""
    try:
        context = ssl.create_default_context(cafile=str(ca_file) if ca_file else None)
    except FileNotFoundError:
        raise TlsConfigError(f"CA file {ca_file}: no such file (expected the lab CA's "
                             "certificate, PEM)") from None
    except (ssl.SSLError, OSError) as exc:
        raise TlsConfigError(f"CA file {ca_file}: cannot be read as PEM certificates: "
                             f"{exc}") from None
    if ca_file is not None and not context.get_ca_certs():
        raise TlsConfigError(f"CA file {ca_file}: holds no CA certificate (expected "
                             "-----BEGIN CERTIFICATE----- blocks of the lab CA)")
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    return context


def describe_failure(exc: ssl.SSLCertVerificationError, url: str, ca_file: Path | None) -> str:
    """The sentence `wimucal agent` exits with when the server's certificate is refused."""
    trusted = f"the lab CA in {ca_file}" if ca_file else "the system's certificate store"
    return (f"the server's certificate at {url} failed verification against {trusted}: "
            f"{exc.verify_message or exc.reason or exc}. Not connecting: the agent never falls "
            "back to ws://. Give the CA that signed the server's certificate with --ca-file "
            "(or WIMUCAL_CA_FILE), and check that the certificate names the host in --server "
            "(docs/deploy.md, TLS)")
