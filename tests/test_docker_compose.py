"""docker-compose.yml parses, names the three services, and sets only real settings."""
from __future__ import annotations

import json

import yaml

from app.db import PROJECT_ROOT
from app.settings import Settings


def _compose() -> dict:
    return yaml.safe_load((PROJECT_ROOT / "docker-compose.yml").read_text())


def test_services_are_server_database_and_simulated_station():
    services = _compose()["services"]
    assert set(services) == {"db", "server", "station"}
    assert services["server"]["command"] == ["wimucal", "serve"]
    script = services["station"]["command"][-1]
    assert "wimucal simulate" in script and "wimucal agent --server http://server:8000" in script


def test_server_environment_names_exist_in_settings_and_validate():
    environment = _compose()["services"]["server"]["environment"]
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
    tokens = json.loads(services["server"]["environment"]["WIMUCAL_STATION_TOKENS"])
    assert tokens == {"sim-station": services["station"]["environment"]["WIMUCAL_STATION_TOKEN"]}
