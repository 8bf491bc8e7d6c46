"""Test profiles: the server's table mirrors app.contracts.profiles, where the numbers live."""
from __future__ import annotations

from dataclasses import asdict

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.contracts.profiles import PROFILES
from app.contracts.profiles import Profile as ProfileTable
from app.models import Profile
from app.services import Invalid, NotFound


def _row_values(profile: ProfileTable) -> dict:
    values = profile.as_dict()
    return {key: values[key] for key in ("program", "stimulus", "needs_radius",
                                         "description", "steps")}


def sync_profiles(session: Session) -> None:
    """Insert or update the profiles table from app.contracts.profiles.PROFILES (on every start).

    Runs keep a snapshot of their profile, so updating a profile never changes a past run.
    """
    stored = {p.name: p for p in session.scalars(select(Profile))}
    for name, profile in PROFILES.items():
        values = _row_values(profile)
        row = stored.get(name)
        if row is None:
            session.add(Profile(name=name, **values))
        else:
            for key, value in values.items():
                if getattr(row, key) != value:
                    setattr(row, key, value)


def list_profiles(session: Session) -> list[Profile]:
    return list(session.scalars(select(Profile).order_by(Profile.name)))


def get_profile(session: Session, name: str) -> Profile:
    profile = session.scalar(select(Profile).where(Profile.name == name))
    if profile is None:
        known = ", ".join(p.name for p in list_profiles(session))
        raise NotFound(f"no profile named {name!r}; expected one of: {known}")
    return profile


def snapshot(profile: Profile, radius_m: float | None) -> dict:
    """What a run records of its profile: the row plus the step table for its radius."""
    if profile.needs_radius:
        if radius_m is None:
            raise Invalid(f"profile {profile.name!r} applies a centripetal stimulus: "
                          "radius_m (metres from the rotation axis, > 0) is required")
        # The centripetal step table is a function of the radius (app/contracts/profiles.py).
        try:
            steps = [asdict(s) for s in PROFILES[profile.name].steps(radius_m)]
        except ValueError as exc:
            raise Invalid(str(exc)) from None
    else:
        steps = profile.steps
    return {"name": profile.name, "program": profile.program, "stimulus": profile.stimulus,
            "needs_radius": profile.needs_radius, "radius_m": radius_m,
            "description": profile.description, "steps": steps}
