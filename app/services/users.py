"""Users: create, log in (with a lockout after repeated failures), change role or password,
disable, list. Usernames are stored lower-case and matched case-insensitively.
"""
from __future__ import annotations

import re
from datetime import timedelta

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.auth import passwords
from app.models import ROLES, User, UserSession, as_utc, utcnow
from app.services import Conflict, Invalid, NotFound, ServiceError

USERNAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,63}$")
# Five wrong passwords in a row lock the account for five minutes: a guessing script gets
# about 1400 tries a day instead of thousands a second, a mistyping person waits a coffee.
LOCKOUT_FAILURES = 5
LOCKOUT_S = 300


class LoginRefused(ServiceError):
    """Wrong username or password, a disabled account, or a locked one."""

    status = 401


def normalise_username(username: str) -> str:
    name = (username or "").strip().lower()
    if not USERNAME.match(name):
        raise Invalid(f"username {username!r}: expected 1-64 characters of letters, digits, "
                      "'.', '_' or '-', starting with a letter or digit")
    return name


def check_role(role: str) -> str:
    if role not in ROLES:
        raise Invalid(f"role {role!r}: expected one of {', '.join(ROLES)}")
    return role


def check_password(password: str) -> str:
    if not passwords.MIN_PASSWORD_CHARS <= len(password or "") <= passwords.MAX_PASSWORD_CHARS:
        raise Invalid(f"password: expected {passwords.MIN_PASSWORD_CHARS} to "
                      f"{passwords.MAX_PASSWORD_CHARS} characters")
    return password


def find_user(session: Session, username: str) -> User | None:
    return session.scalar(select(User).where(User.username == (username or "").strip().lower()))


def get_user(session: Session, username: str) -> User:
    user = find_user(session, username)
    if user is None:
        raise NotFound(f"no user named {username!r}")
    return user


def create_user(session: Session, username: str, role: str, password: str) -> User:
    name = normalise_username(username)
    check_role(role)
    check_password(password)
    if find_user(session, name) is not None:
        raise Conflict(f"a user named {name!r} already exists")
    user = User(username=name, role=role, password_hash=passwords.hash_password(password),
                disabled=False, failed_logins=0)
    session.add(user)
    session.flush()
    return user


def end_sessions(session: Session, user: User) -> None:
    """Log the user out everywhere (a new password, a disabled account)."""
    session.execute(update(UserSession).where(UserSession.user_id == user.id,
                                              UserSession.revoked_at.is_(None))
                    .values(revoked_at=utcnow()))


def update_user(session: Session, username: str, *, role: str | None = None,
                password: str | None = None, disabled: bool | None = None) -> User:
    """Change what is given; a new password or disabling ends the user's sessions."""
    user = get_user(session, username)
    if role is not None:
        user.role = check_role(role)
    if password is not None:
        user.password_hash = passwords.hash_password(check_password(password))
        user.failed_logins, user.locked_until = 0, None
    if disabled is not None:
        user.disabled = disabled
    if password is not None or disabled:
        end_sessions(session, user)
    return user


def authenticate(session: Session, username: str, password: str) -> User:
    """The user if the password is right; LoginRefused otherwise. The caller commits either
    way, so failures are counted."""
    user = find_user(session, username)
    now = utcnow()
    if user is not None and user.locked_until and as_utc(user.locked_until) > now:
        raise LoginRefused(f"too many failed logins: {user.username!r} is locked until "
                           f"{as_utc(user.locked_until):%H:%M:%S} UTC")
    if not passwords.verify_password(user.password_hash if user else None, password or ""):
        if user is not None:
            user.failed_logins += 1
            if user.failed_logins >= LOCKOUT_FAILURES:
                user.locked_until, user.failed_logins = now + timedelta(seconds=LOCKOUT_S), 0
        raise LoginRefused("wrong username or password")
    assert user is not None  # verify_password refuses a missing user's None hash
    if user.disabled:
        raise LoginRefused(f"user {user.username!r} is disabled; ask an admin")
    user.failed_logins, user.locked_until = 0, None
    if passwords.needs_rehash(user.password_hash):
        user.password_hash = passwords.hash_password(password)
    return user


def list_users(session: Session) -> list[User]:
    return list(session.scalars(select(User).order_by(User.username)))
