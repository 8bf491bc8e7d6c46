"""Password hashing with argon2id (argon2-cffi's RFC 9106 low-memory profile)."""
from __future__ import annotations

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

# argon2-cffi's defaults: t=3, m=64 MiB, p=4, about 50 ms a hash here; slow enough that a
# stolen database cannot be brute-forced cheaply, fast enough for a login.
_hasher = PasswordHasher()
MIN_PASSWORD_CHARS = 12
# argon2 hashes any length, but a megabyte "password" is a request to burn CPU.
MAX_PASSWORD_CHARS = 1024
# Verified against when the username is unknown, so a miss takes as long as a wrong password
# and the response time does not reveal which usernames exist. A literal with _hasher's
# parameters (tests/app/test_auth.py checks they match), not one hashed at import: that cost
# every process importing the server ~0.3 s of CPU.
_DUMMY_HASH = ("$argon2id$v=19$m=65536,t=3,p=4$VnuHvV84V7GPbqBsSt7XSw"
               "$Xjg8j8HEKU1FmwWlbq7HRpxpXhDSE1VFx1dZ/I9XBOE")


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """True if `password` matches; always spends one argon2 verification."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and \
            password_hash is not None
    except (VerificationError, InvalidHashError):
        return False


def needs_rehash(password_hash: str) -> bool:
    """The hash was made with older parameters; rehash at the next successful login."""
    return _hasher.check_needs_rehash(password_hash)
