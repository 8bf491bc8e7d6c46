"""Login and logout (the form page, and the same POST for scripts), and GET /api/v1/me.

A browser gets a 303 to `next` with the session cookie; a script (no text/html in Accept)
gets the cookie and a JSON `Me` carrying the CSRF token it must send on writes.
"""
from __future__ import annotations

from fastapi import APIRouter, Form, Request
from fastapi.responses import JSONResponse, RedirectResponse, Response

from app.auth import access, csrf, sessions
from app.auth.login_redirect import wants_page
from app.deps import CurrentUser, SessionDep, SettingsDep
from app.pages.templating import local_path, render
from app.schemas_auth import Me
from app.services import audit, users

router = APIRouter(include_in_schema=False)
me_router = APIRouter(tags=["auth"])


def _me(user, settings, cookie: str) -> Me:
    return Me(username=user.username, role=user.role,
              csrf_token=csrf.token_for(settings.secret_key, cookie))


@router.get("/login")
def view_login(request: Request, next: str = "/"):
    return render(request, "login.html", {"next": local_path(next), "username": "",
                                          "error": None})


@router.post("/login")
def login(request: Request, session: SessionDep, settings: SettingsDep,
          username: str = Form(..., max_length=64), password: str = Form(..., max_length=1024),
          next: str = Form("/")):
    try:
        user = users.authenticate(session, username, password)
    except users.LoginRefused as exc:
        audit.record(session, username.strip()[:128] or "?", "login-refused", "session",
                     {"reason": exc.message})
        session.commit()  # the failure count and the lockout
        challenge = {"WWW-Authenticate": access.COOKIE_CHALLENGE}
        if wants_page(request):
            return render(request, "login.html", {"next": local_path(next), "error": exc.message,
                                                  "username": username}, status_code=401,
                          headers=challenge)
        return JSONResponse({"detail": exc.message}, status_code=401, headers=challenge)
    cookie = sessions.start_session(session, user, settings)
    audit.record(session, user.username, "login", "session")
    session.commit()
    response: Response = (RedirectResponse(local_path(next), status_code=303)
                          if wants_page(request) else
                          JSONResponse(_me(user, settings, cookie).model_dump()))
    sessions.set_cookie(response, cookie, settings)
    return response


@router.post("/logout")
def logout(request: Request, session: SessionDep, settings: SettingsDep, user: CurrentUser):
    sessions.end_session(session, request.cookies[sessions.SESSION_COOKIE])
    audit.record(session, user.username, "logout", "session")
    session.commit()
    response = RedirectResponse("/login", status_code=303)
    sessions.clear_cookie(response, settings)
    return response


@me_router.get("/me", response_model=Me)
def read_me(request: Request, settings: SettingsDep, user: CurrentUser) -> Me:
    """The logged-in user and the CSRF token of this session."""
    return _me(user, settings, request.cookies[sessions.SESSION_COOKIE])
