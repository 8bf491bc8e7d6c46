"""The admin page (admins only): users, API tokens, stations with revoke, and the audit log
(who started, aborted, re-analysed, reviewed and exported what, and when)."""
from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter, Query, Request
from sqlalchemy.orm import Session

from app.deps import AdminUser, HubDep, SessionDep
from app.models import ApiToken, Station
from app.pages.templating import render, see_other
from app.services import NotFound, audit, revocations, stations, tokens, users

router = APIRouter(prefix="/admin")
AUDIT_PAGE_SIZE = 100


@router.get("")
def view_admin(request: Request, session: SessionDep, hub: HubDep, _admin: AdminUser,
               action: str = Query("", max_length=32), actor: str = Query("", max_length=128),
               subject: str = Query("", max_length=128),
               before_id: int | None = Query(None, ge=1)):
    events = audit.list_events(session, action=action or None, actor=actor.strip() or None,
                               subject=subject.strip() or None, before_id=before_id,
                               limit=AUDIT_PAGE_SIZE + 1)
    online = hub.online_stations() if hub is not None else {}
    return render(request, "admin.html", {
        "section": "admin", "users": users.list_users(session),
        "tokens": tokens.list_tokens(session),
        "stations": [(s, s.name in online) for s in stations.list_stations(session)],
        "events": events[:AUDIT_PAGE_SIZE], "has_older": len(events) > AUDIT_PAGE_SIZE,
        "actions": audit.ACTIONS, "filters": {"action": action, "actor": actor.strip(),
                                              "subject": subject.strip()}})


# What the page may revoke: the URL's kind -> the service that revokes and audits it.
REVOCABLE: dict[str, Callable[[Session, str, str], Station | ApiToken]] = {
    "stations": revocations.revoke_station, "tokens": revocations.revoke_token}


@router.post("/{kind}/{name}/revoke")
def revoke_from_page(request: Request, session: SessionDep, hub: HubDep, admin: AdminUser,
                     kind: str, name: str):
    try:
        if kind not in REVOCABLE:
            raise NotFound(f"nothing to revoke under {kind!r}: expected stations or tokens")
        revoked = REVOCABLE[kind](session, admin.username, name)
    except NotFound as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=404)
    session.commit()
    if kind == "stations":
        revocations.disconnect_station(hub, revoked.name)
    return see_other(request, str(request.url_for("view_admin").path) + f"#{kind}")
