"""`wimucal serve`'s TLS settings: the pair goes together, and a bad pair is refused before
the server starts, saying what was expected."""
from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError

from app import serve_cli
from app.settings import Settings
from tests.lab_tls import lab_ca_files


def serve_args(tmp_path, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve_cli.add_arguments(parser)
    return parser.parse_args(["--data-dir", str(tmp_path / "data"), *argv])


def test_flags_name_the_certificate_and_key(tmp_path):
    files = lab_ca_files(tmp_path, "127.0.0.1")
    settings = serve_cli.settings_from(serve_args(
        tmp_path, "--tls-certfile", str(files.certfile), "--tls-keyfile", str(files.keyfile)))
    assert settings.serves_tls and settings.tls_keyfile == files.keyfile
    serve_cli.check_tls_files(settings)  # a good pair passes


def test_a_certificate_without_its_key_is_refused(tmp_path):
    with pytest.raises(ValidationError, match="go together"):
        Settings(data_dir=tmp_path, tls_certfile=tmp_path / "server.pem")


@pytest.mark.parametrize("case, message", [
    ("missing key", "no such file"),
    ("key of another certificate", "cannot serve HTTPS"),
    ("certificate as key", "cannot serve HTTPS"),
])
def test_a_bad_pair_is_refused_before_serving(tmp_path, capsys, case, message):
    files = lab_ca_files(tmp_path / "a", "127.0.0.1")
    other = lab_ca_files(tmp_path / "b", "127.0.0.1")
    keyfile = {"missing key": tmp_path / "absent.key",
               "key of another certificate": other.keyfile,
               "certificate as key": files.certfile}[case]
    args = serve_args(tmp_path, "--tls-certfile", str(files.certfile),
                      "--tls-keyfile", str(keyfile))
    assert serve_cli.run(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("wimucal serve: ") and message in err, err
    assert not (tmp_path / "data").exists()  # refused before the database was touched
