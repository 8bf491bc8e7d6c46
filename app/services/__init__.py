"""Services: the server's logic as plain functions taking a SQLAlchemy Session.

Routes and the agent link call these; they raise the errors below, which the API maps to HTTP
statuses in one place (app/main.py). A service never commits: the caller owns the
transaction, so a failure leaves nothing half-written.
"""
from __future__ import annotations


class ServiceError(Exception):
    """Base of the errors a service raises; `status` is the HTTP status the API answers."""

    status = 400

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFound(ServiceError):
    status = 404


class Conflict(ServiceError):
    """The request is well-formed but clashes with what is stored (or a station's state)."""

    status = 409


class Invalid(ServiceError):
    """A value is malformed; the message says what was expected."""

    status = 422
