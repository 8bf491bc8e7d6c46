"""deploy/: the systemd units, environment files and udev rule a lab installs (docs/deploy.md).

- `systemd-analyze verify` accepts every unit with no warning (their ExecStart pointed at this
  checkout's `wimucal`; the real path is /opt/wimucal/.venv).
- The units say what the issue asks: restart on failure, start after the network, user
  wimucal, the agent in group dialout, state directories, an environment file; and their
  command lines parse with wimucal's own argument parser under the example environment files,
  whose every name is a real setting.
- The backup unit's command, run as systemd would run it, writes one timestamped backup.
- The udev rule is well formed, gives the ports to group dialout and makes the names the agent's
  example names.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agent.devices.port_names import replug_advice
from app.cli import build_parser
from app.db import PROJECT_ROOT, upgrade_database
from app.services.backup import read_manifest
from app.settings import Settings

DEPLOY = PROJECT_ROOT / "deploy"
UNITS = sorted((DEPLOY / "systemd").iterdir())
INSTALLED_WIMUCAL = "/opt/wimucal/.venv/bin/wimucal"
THIS_WIMUCAL = str(Path(sys.executable).parent / "wimucal")


def parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    """A unit file's sections -> key -> values (a key may repeat)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, value = line.split("=", 1)
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def parse_env(path: Path, *, commented: bool = False) -> dict[str, str]:
    """NAME=value lines (and `#NAME=value` ones too with commented=True), later ones winning."""
    pattern = re.compile(r"^(#)?([A-Z][A-Z0-9_]*)=(.*)$")
    values = {}
    for line in path.read_text().splitlines():
        match = pattern.match(line.strip())
        if match and (commented or not match.group(1)):
            values[match.group(2)] = match.group(3)
    return values


def unit(name: str) -> dict[str, dict[str, list[str]]]:
    return parse_unit(DEPLOY / "systemd" / name)


def verify_units(tmp_path: Path, edit=lambda text: text) -> tuple[int, list[str]]:
    """systemd-analyze verify on copies of the units: its status and its lines about them."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        if os.environ.get("CI") == "true":
            pytest.fail("systemd-analyze is missing (CI=true: the unit check must run)")
        pytest.skip("systemd-analyze is not installed")
    for path in UNITS:
        (tmp_path / path.name).write_text(edit(path.read_text().replace(INSTALLED_WIMUCAL,
                                                                        THIS_WIMUCAL)))
    result = subprocess.run([tool, "verify", *(str(tmp_path / p.name) for p in UNITS)],
                            capture_output=True, text=True, timeout=120)
    return result.returncode, [line for line in result.stderr.splitlines()
                               if str(tmp_path) in line]


def test_systemd_analyze_verify_accepts_every_unit(tmp_path):
    assert verify_units(tmp_path) == (0, [])


def test_systemd_analyze_verify_would_catch_a_mistake(tmp_path):
    """The check above can fail: a value systemd does not know is reported (with status 0,
    which is why the test reads the lines)."""
    _, lines = verify_units(tmp_path, lambda text: text.replace("Restart=on-failure",
                                                                "Restart=sometimes"))
    assert any("sometimes" in line for line in lines), lines


@pytest.mark.parametrize("name, env_file", [("wimucal-server.service", "server.env.example"),
                                            ("wimucal-agent.service", "agent.env.example")])
def test_the_services_restart_start_after_the_network_and_run_as_wimucal(name, env_file):
    sections = unit(name)
    service = sections["Service"]
    assert service["Restart"] == ["on-failure"]
    assert "network-online.target" in sections["Unit"]["After"][0].split()
    assert sections["Unit"]["Wants"] == ["network-online.target"]
    assert service["User"] == ["wimucal"] and service["Group"] == ["wimucal"]
    assert service["StateDirectory"][0].startswith("wimucal")
    assert service["EnvironmentFile"] == [f"/etc/wimucal/{env_file.removesuffix('.example')}"]
    assert (DEPLOY / "env" / env_file).is_file()
    assert sections["Install"]["WantedBy"] == ["multi-user.target"]


def exec_start(name: str) -> list[str]:
    (command,) = unit(name)["Service"]["ExecStart"]
    argv = shlex.split(command)
    assert argv[0] == INSTALLED_WIMUCAL
    return argv[1:]


def test_the_agent_unit_parses_with_its_example_environment(monkeypatch):
    service = unit("wimucal-agent.service")["Service"]
    assert "dialout" in service["SupplementaryGroups"][0].split()
    example = parse_env(DEPLOY / "env" / "agent.env.example")
    for name, value in example.items():
        monkeypatch.setenv(name, value)
    argv = exec_start("wimucal-agent.service")
    args = build_parser(argv[0]).parse_args(argv)
    assert args.command == "agent"
    assert args.data_dir == Path("/var/lib") / service["StateDirectory"][0]
    assert args.server.startswith("https://") and args.ca_file
    assert args.turntable == example["WIMUCAL_TURNTABLE"]
    # Names that survive a replug, the udev rule's alternatives too.
    every = parse_env(DEPLOY / "env" / "agent.env.example", commented=True)
    for port in (args.turntable, args.base_station, every["WIMUCAL_TURNTABLE"],
                 every["WIMUCAL_BASE_STATION"]):
        assert port.startswith("/dev/") and replug_advice(port) == "", port


def test_the_server_unit_parses_and_its_example_names_only_real_settings(tmp_path):
    argv = exec_start("wimucal-server.service")
    assert build_parser(argv[0]).parse_args(argv).command == "serve"
    every = parse_env(DEPLOY / "env" / "server.env.example", commented=True)
    fields = {f"WIMUCAL_{name.upper()}" for name in Settings.model_fields}
    assert set(every) <= fields, set(every) - fields
    for values in (parse_env(DEPLOY / "env" / "server.env.example"), every):
        given = {k.removeprefix("WIMUCAL_").lower(): v for k, v in values.items()}
        given["secret_key"] = "x" * 43  # the example holds a placeholder, on purpose
        given["data_dir"] = str(tmp_path)
        settings = Settings(**given)
        assert settings.environment == "production" and settings.session_cookie_secure
    assert settings.serves_tls  # the commented alternative: TLS in wimucal serve itself


def test_the_backup_unit_writes_one_timestamped_backup(tmp_path):
    service = unit("wimucal-backup.service")["Service"]
    data_dir = tmp_path / "data"
    upgrade_database(Settings(data_dir=data_dir).database_url)
    (command,) = service["ExecStart"]
    backups = tmp_path / "backups"
    # What systemd runs: %% is a literal %; then this checkout's paths for the lab's.
    command = (command.replace("%%", "%").replace(INSTALLED_WIMUCAL, THIS_WIMUCAL)
               .replace("/var/backups/wimucal", str(backups)))
    assert service["ReadWritePaths"] == ["/var/backups/wimucal"]
    env = {**os.environ, "WIMUCAL_DATA_DIR": str(data_dir)}
    result = subprocess.run(shlex.split(command), env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    (made,) = backups.iterdir()
    assert re.fullmatch(r"\d{8}T\d{6}Z", made.name), made.name
    assert read_manifest(made)["schema_revision"]
    timer = unit("wimucal-backup.timer")
    assert timer["Timer"]["Persistent"] == ["true"]


RULE_FIELD = re.compile(r'^(?P<key>[A-Z]+(\{[^}]+\})?)(?P<op>==|!=|\+=|:=|=)"(?P<value>[^"]*)"$')
MATCH_KEYS = {"SUBSYSTEM", "KERNEL", "KERNELS", "ATTRS", "ENV"}
ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "OWNER"}


def test_the_udev_rule_is_well_formed_and_names_the_agent_ports():
    rules = [line for line in (DEPLOY / "udev" / "99-wimucal-serial.rules").read_text()
             .splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert len(rules) == 2
    symlinks = set()
    for rule in rules:
        fields = [RULE_FIELD.match(field.strip()) for field in rule.split(",")]
        assert all(fields), rule
        for field in fields:
            key = field["key"].split("{")[0]
            assert key in MATCH_KEYS | ASSIGN_KEYS, key
            assert (field["op"] in ("==", "!=")) == (key in MATCH_KEYS), field.group(0)
        values = {f["key"]: f["value"] for f in fields}
        assert values["SUBSYSTEM"] == "tty" and values["GROUP"] == "dialout"
        symlinks.add(values["SYMLINK"])
    # The agent's example offers the rule's names (its later, commented lines).
    every = parse_env(DEPLOY / "env" / "agent.env.example", commented=True)
    assert {every["WIMUCAL_TURNTABLE"], every["WIMUCAL_BASE_STATION"]} == \
        {f"/dev/{name}" for name in symlinks}
