"""Page query for the profiles page (the limits page: limits_form.py)."""
from __future__ import annotations

from dataclasses import dataclass

from markupsafe import Markup
from sqlalchemy.orm import Session

from app.models import Profile
from app.pages import charts
from app.pages.progress import nominal_duration_s
from app.services import profiles


@dataclass(frozen=True)
class ProfileView:
    profile: Profile
    duration_s: float
    figure_json: Markup


def profile_views(session: Session) -> list[ProfileView]:
    return [ProfileView(p, nominal_duration_s(p.steps),
                        charts.figure_json(charts.profile_staircase(p.steps)))
            for p in profiles.list_profiles(session)]

