"""docker-compose.yml parses, names its services, sets only real settings, and its services'
commands and healthchecks work when run as processes (no Docker engine here): both server
replicas' commands serve one PostgreSQL and their healthchecks pass within the retries compose
gives them, the station's command connects through a balancer, the database's healthcheck
passes against the local PostgreSQL. The balancer service is Caddy, which this machine lacks:
tests/balancer.py stands in for it (round robin, no sticky sessions)."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml

from app.db import PROJECT_ROOT
from app.settings import Settings
from tests.balancer import RoundRobinBalancer
from tests.processes import free_port, stop_process, system_tool, wait_until

VENV_BIN = str(Path(sys.executable).parent)


def _compose() -> dict:
    return yaml.safe_load((PROJECT_ROOT / "docker-compose.yml").read_text())


def test_services_are_two_replicas_a_balancer_the_database_and_a_station():
    services = _compose()["services"]
    assert set(services) == {"db", "server-a", "server-b", "lb", "station"}
    for replica in ("server-a", "server-b"):
        assert services[replica]["command"] == ["wimucal", "serve"]
    assert services["server-b"]["environment"]["WIMUCAL_MIGRATE_ON_START"] == "false"
    assert "./deploy/proxy/Caddyfile.replicas:/etc/caddy/Caddyfile:ro" in \
        services["lb"]["volumes"]
    caddyfile = (PROJECT_ROOT / "deploy/proxy/Caddyfile.replicas").read_text()
    assert "reverse_proxy server-a:8000 server-b:8000" in caddyfile
    assert "health_uri /readyz" in caddyfile
    script = services["station"]["command"][-1]
    assert "wimucal simulate" in script and "exec wimucal agent" in script
    assert services["station"]["environment"]["WIMUCAL_SERVER"] == "http://lb:8000"


@pytest.mark.parametrize("replica", ["server-a", "server-b"])
def test_server_environment_names_exist_in_settings_and_validate(replica):
    environment = _compose()["services"][replica]["environment"]
    fields = {f"WIMUCAL_{name.upper()}" for name in Settings.model_fields}
    assert set(environment) <= fields, set(environment) - fields
    settings = Settings(**{k.removeprefix("WIMUCAL_").lower(): v
                           for k, v in environment.items()
                           if k != "WIMUCAL_STATION_TOKENS"},
                        station_tokens=json.loads(environment["WIMUCAL_STATION_TOKENS"]))
    assert settings.database_url.startswith("postgresql+psycopg://")
    assert settings.environment == "production"


def test_station_token_matches_the_server_provisioning():
    services = _compose()["services"]
    tokens = json.loads(services["server-a"]["environment"]["WIMUCAL_STATION_TOKENS"])
    assert tokens == {"sim-station": services["station"]["environment"]["WIMUCAL_STATION_TOKEN"]}


def _seconds(duration: str) -> float:
    match = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|m)", duration)
    assert match, f"expected a compose duration like 3s, got {duration!r}"
    return float(match[1]) * {"ms": 0.001, "s": 1.0, "m": 60.0}[match[2]]


def _argv(test: list[str]) -> list[str]:
    """A compose healthcheck `test` as the argv Docker runs."""
    kind, *rest = test
    if kind == "CMD":
        return rest
    assert kind == "CMD-SHELL", f"expected CMD or CMD-SHELL, got {kind!r}"
    return ["sh", "-c", rest[0]]


def _unescape(script: str) -> str:
    return script.replace("$$", "$")  # compose's escape for a literal $


def _environment(service: dict, **overrides: str) -> dict[str, str]:
    return {**os.environ, "PATH": f"{VENV_BIN}:{os.environ['PATH']}",
            **{k: str(v) for k, v in service.get("environment", {}).items()}, **overrides}


def _healthy(service: dict, env: dict[str, str], alive: subprocess.Popen | None = None) -> None:
    """Run the service's healthcheck as compose would: every `interval`, each within
    `timeout`, healthy at the first pass, unhealthy after `retries` failures."""
    check = service["healthcheck"]
    interval_s, timeout_s = _seconds(check["interval"]), _seconds(check["timeout"])
    failures: list[str] = []

    def passes() -> bool:
        if alive is not None:
            assert alive.poll() is None, f"the service's command exited ({alive.returncode})"
        try:
            result = subprocess.run(_argv(check["test"]), env=env, capture_output=True,
                                    text=True, timeout=timeout_s, cwd=PROJECT_ROOT)
        except subprocess.TimeoutExpired:
            failures.append("timed out")
            return False
        failures.append(result.stderr.strip()[-300:])
        return result.returncode == 0

    retries = check["retries"]
    for _ in range(retries):
        if passes():
            return
        time.sleep(interval_s)  # compose's pause between checks: the budget under test
    raise AssertionError(f"the healthcheck failed {retries} times; last: {failures[-1]!r}")


@pytest.fixture
def compose_servers(tmp_path, database_url):
    """Both replicas' commands, each on a free port, on one fresh PostgreSQL database, each
    started once the one before it is healthy (as compose's depends_on says)."""
    started: list[subprocess.Popen] = []
    logs = []

    def start(name: str) -> tuple[dict, dict[str, str], subprocess.Popen, str]:
        service = _compose()["services"][name]
        port = free_port()
        env = _environment(service, WIMUCAL_PORT=str(port), WIMUCAL_HOST="127.0.0.1",
                           WIMUCAL_DATA_DIR=str(tmp_path / name),
                           WIMUCAL_DATABASE_URL=database_url)
        logs.append(log := (tmp_path / f"{name}.log").open("w"))
        process = subprocess.Popen(service["command"], env=env, cwd=tmp_path, stdout=log,
                                   stderr=subprocess.STDOUT)
        started.append(process)
        _healthy(service, env, alive=process)
        return service, env, process, f"http://127.0.0.1:{port}"

    try:
        yield start
    finally:
        for process in started:
            stop_process(process)
        for log in logs:
            log.close()


def test_the_database_healthcheck_passes_against_a_running_postgresql():
    system_tool("pg_isready")
    service = _compose()["services"]["db"]
    _healthy(service, _environment(service))


@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_both_replicas_turn_healthy_and_the_station_comes_online(compose_servers, tmp_path):
    _, env, _, url_a = compose_servers("server-a")
    _, _, _, url_b = compose_servers("server-b")
    for url in (url_a, url_b):
        assert httpx.get(f"{url}/healthz", timeout=10).json() == {"status": "ok"}
    balancer = RoundRobinBalancer([int(u.rsplit(":", 1)[1]) for u in (url_a, url_b)])

    token = subprocess.run(["wimucal", "token", "create", "compose-probe"], env=env,
                           text=True, check=True, capture_output=True).stdout.split()[0]
    station_service = _compose()["services"]["station"]
    station_env = _environment(station_service, WIMUCAL_SERVER=balancer.url,
                               AGENT_DATA_DIR=str(tmp_path / "agent"),
                               SIM_PORTS=str(tmp_path / "sim.json"))
    command = [_unescape(part) for part in station_service["command"]]
    station = subprocess.Popen(command, env=station_env, cwd=tmp_path, start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with httpx.Client(base_url=url_b, timeout=10,
                          headers={"Authorization": f"Bearer {token}"}) as client:

            def online() -> bool:
                assert station.poll() is None, f"the station exited ({station.returncode})"
                listed = client.get("/api/v1/stations").raise_for_status().json()
                return any(s["name"] == "sim-station" and s["online"] for s in listed)

            wait_until(online, 60, "the compose station to come online", interval_s=0.5)
    finally:
        os.killpg(station.pid, signal.SIGTERM)  # the shell, the simulator and the agent
        station.wait(30)
        balancer.close()
