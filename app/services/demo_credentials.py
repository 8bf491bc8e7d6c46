"""The demo's account and API token (`wimucal demo`), fresh each time the demo starts."""
from __future__ import annotations

import secrets

from sqlalchemy.orm import Session

from app.services import NotFound, tokens, users

DEMO_USERNAME = "demo"
DEMO_TOKEN_NAME = "demo-export"


def provision_demo_credentials(session: Session) -> tuple[str, str, str]:
    """(username, password, API token): an admin account and an export token, new secrets on
    every call (an earlier demo's are replaced). The caller commits."""
    password = secrets.token_urlsafe(12)  # 16 characters, above the 12-character minimum
    if users.find_user(session, DEMO_USERNAME) is None:
        users.create_user(session, DEMO_USERNAME, "admin", password)
    else:
        users.update_user(session, DEMO_USERNAME, role="admin", password=password,
                          disabled=False)
    try:
        token = tokens.reissue_token(session, DEMO_TOKEN_NAME)
    except NotFound:
        _, token = tokens.create_token(session, DEMO_TOKEN_NAME, "export", created_by="demo")
    return DEMO_USERNAME, password, token
