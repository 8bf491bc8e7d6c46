"""The server's one settings class: every setting has a name, a safe default and help text.

Values come from WIMUCAL_* environment variables (e.g. WIMUCAL_DATABASE_URL); `wimucal serve`
flags override them. Tests build `Settings(...)` explicitly instead of touching the environment.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

# A placeholder that is fine on a developer's laptop and refused in production.
DEVELOPMENT_SECRET = "change-this-development-secret"
# token_urlsafe(32) gives 43 characters; a shorter production key is a typo or a password.
MIN_SECRET_KEY_CHARS = 32


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="WIMUCAL_", extra="ignore")

    environment: Literal["development", "production"] = Field(
        "development", description="'production' refuses the development secret key and "
        "marks the session cookie Secure (HTTPS only).")
    host: str = Field("127.0.0.1", description="Address the web server listens on; "
                      "0.0.0.0 to accept other machines (the lab PCs' agents).")
    port: int = Field(8000, ge=1, le=65535, description="TCP port of the web server.")
    data_dir: Path = Field(Path("data"), description="Directory for the embedded SQLite "
                           "database and other server files; created when missing.")
    database_url: str = Field("", description="SQLAlchemy URL: empty for SQLite in data_dir "
                              "(wimucal.db), or postgresql+psycopg://user@host:5432/db.")
    migrate_on_start: bool = Field(True, description="Run Alembic migrations to head on "
                                   "start; when false the server refuses an out-of-date "
                                   "database with a message saying how to upgrade it.")
    station_tokens: dict[str, str] = Field(default_factory=dict, description="Stations to "
                                           "create or update on start, as JSON "
                                           "{name: token}; tokens of 32+ random characters.")
    secret_key: str = Field(DEVELOPMENT_SECRET, description="Derives each browser "
                            "session's CSRF token (app/auth/csrf.py); must be set to a random "
                            f"value of {MIN_SECRET_KEY_CHARS}+ characters in production.")
    session_max_age_s: int = Field(8 * 3600, gt=0, description="Lifetime of a browser "
                                   "session in seconds (one working shift).")
    tls_certfile: Path | None = Field(None, description="PEM certificate (chain) for "
                                      "HTTPS; with tls_keyfile, `wimucal serve` terminates "
                                      "TLS itself. Leave both unset behind a reverse proxy "
                                      "that does (docs/deploy.md).")
    tls_keyfile: Path | None = Field(None, description="PEM private key of tls_certfile, "
                                     "unencrypted, readable by the service user only.")
    chromium_path: Path = Field(Path("/usr/bin/chromium"), description="Chromium (Debian's "
                                "chromium package) that prints calibration certificates to "
                                "PDF (app/pages/pdf.py); without it certificates are HTML "
                                "only.")
    engine_workers: int = Field(1, ge=0, description="Processes that run the calibration "
                                "engine (each run's analysis at its end, and re-analyses), so "
                                "it never holds up step acks or pages; 0 runs it in the "
                                "request's own thread.")
    metrics_token: str | None = Field(None, description="Bearer token a Prometheus scraper "
                                      "sends to GET /metrics; unset: admins only.")
    session_cookie_secure: bool | None = Field(None, description="Send the session cookie "
                                               "over HTTPS only; unset means true in "
                                               "production and false in development "
                                               "(plain http://127.0.0.1).")

    @model_validator(mode="after")
    def _derive_and_check(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{(self.data_dir / 'wimucal.db').as_posix()}"
        if (self.tls_certfile is None) != (self.tls_keyfile is None):
            raise ValueError("WIMUCAL_TLS_CERTFILE and WIMUCAL_TLS_KEYFILE go together: give "
                             "both for HTTPS, or neither (plain HTTP, or behind a reverse "
                             "proxy that terminates TLS)")
        if self.session_cookie_secure is None:
            self.session_cookie_secure = self.environment == "production"
        if self.environment == "production" and (self.secret_key == DEVELOPMENT_SECRET or
                                                 len(self.secret_key) < MIN_SECRET_KEY_CHARS):
            raise ValueError(f"WIMUCAL_SECRET_KEY must be set to a random value of "
                             f"{MIN_SECRET_KEY_CHARS}+ characters in production, e.g. "
                             "`python -c 'import secrets; print(secrets.token_urlsafe())'`")
        return self

    @property
    def serves_tls(self) -> bool:
        return self.tls_certfile is not None

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")
