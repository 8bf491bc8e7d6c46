"""Authentication and authorisation: password hashing, browser sessions, CSRF, role checks.

app/deps.py turns these into the aliases routes use (`CurrentUser`, `OperatorUser`, ...);
docs/security.md describes the scheme for page authors and API clients.
"""
