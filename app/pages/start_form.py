"""The start-a-run form: its choices, and which field each mistake belongs to.

The services check every value again when the run is created; here each check is made with
the same function the service uses (normalise_serial, Mount.parse, ...) so that the message
lands beside the field it concerns, and a busy or offline station, or one whose reference
equipment is out of date (services/equipment.py), is refused before a run row is written for
it. Only an admin sees the override field, and only when the references are what stops it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from app.contracts.orientation import Mount, OrientationError
from app.models import RUN_KINDS
from app.services import (
    Invalid,
    NotFound,
    ServiceError,
    devices,
    equipment,
    profiles,
    stations,
    unit_calibrations,
)

DEFAULT_PROFILE = "gyrtst2p"  # the paper's Gyro Test 2P
DEFAULT_ORIENTATION = "+z"
# The mountings people use most; any "<up>[,<inward>]" is accepted.
COMMON_ORIENTATIONS = ("+z", "-z", "+x", "-x", "+y", "-y", "+z,+x", "+z,+y", "+x,+y", "+y,+x")
# No operator field: the run records the logged-in user who starts it (traceability).
FIELDS = ("station", "device_serial", "profile", "orientation", "radius_m", "kind",
          "reference_override")


@dataclass
class StartForm:
    values: dict[str, str]
    errors: dict[str, str] = field(default_factory=dict)
    cleaned: dict[str, Any] = field(default_factory=dict)
    reference_problems: list[str] = field(default_factory=list)  # why the references stop it

    @property
    def valid(self) -> bool:
        return not self.errors


def propose_next(session: Session, query: dict[str, str]) -> dict[str, str]:
    """A known unit's form proposes its plan's next mounting, unless a profile was chosen."""
    if query.get("profile") or not query.get("device_serial"):
        return query
    feedback = serial_feedback(session, query["device_serial"])
    item = feedback.get("next")
    if item is None:
        return query
    proposed = {**query, "profile": item.profiles[0], "orientation": item.orientation}
    if item.radius_m is not None:
        proposed["radius_m"] = str(item.radius_m)
    return proposed


def blank_form(query: dict[str, str]) -> StartForm:
    values = {name: (query.get(name) or "").strip() for name in FIELDS}
    values["profile"] = values["profile"] or DEFAULT_PROFILE
    values["orientation"] = values["orientation"] or DEFAULT_ORIENTATION
    values["kind"] = values["kind"] or "calibration"
    return StartForm(values)


def _check_station(session: Session, hub, name: str) -> str | None:
    if not name:
        return "Choose the station (turntable) the unit is mounted on."
    try:
        stations.get_station(session, name)
    except NotFound as exc:
        return exc.message
    live = (hub.online_stations() if hub is not None else {}).get(name)
    if live is None:
        return f"Station {name} is offline: its agent is not connected. Start the agent on " \
               "the turntable PC, or choose another station."
    if live["active_run_id"] is not None:
        return f"Station {name} is busy with run {live['active_run_id']}. Wait for it to " \
               "finish or abort it first."
    return None


def _parse_radius(text: str, needs_radius: bool) -> tuple[float | None, str | None]:
    if not text:
        return None, ("This profile spins the unit off-centre: enter the radius in metres "
                      "from the rotation axis to the sensor, e.g. 0.1.") if needs_radius else None
    try:
        radius_m = float(text.replace(",", "."))
    except ValueError:
        return None, f"Radius {text!r}: expected a number of metres, e.g. 0.1."
    if not (math.isfinite(radius_m) and 0 < radius_m <= 1):
        return None, f"Radius {text} m: expected more than 0 and at most 1 m (the table's plate)."
    return radius_m, None


def _check_references(session: Session, form: StartForm, needs_radius: bool,
                      may_override: bool) -> None:
    station = stations.get_station(session, form.values["station"])
    problems = equipment.check(session, station, needs_radius).problems
    if not problems:
        return
    form.reference_problems = problems
    override = form.values["reference_override"]
    if may_override and override:
        form.cleaned["reference_override"] = override
    elif may_override:
        form.errors["station"] = equipment.refusal(station, problems) + \
            " To run anyway, give the reason for the override below."
    else:
        form.errors["station"] = equipment.refusal(station, problems)


def validate(session: Session, hub, form: StartForm, may_override: bool = False) -> StartForm:
    """`may_override`: the user is an admin, who may start despite out-of-date references."""
    v, errors, cleaned = form.values, form.errors, form.cleaned
    if message := _check_station(session, hub, v["station"]):
        errors["station"] = message
    try:
        cleaned["device_serial"] = devices.normalise_serial(v["device_serial"])
    except ServiceError as exc:
        errors["device_serial"] = ("Scan or type the unit's serial number." if not
                                   v["device_serial"] else exc.message)
    needs_radius = False
    try:
        needs_radius = profiles.get_profile(session, v["profile"]).needs_radius
    except NotFound as exc:
        errors["profile"] = exc.message
    try:
        cleaned["orientation"] = str(Mount.parse(v["orientation"]))
    except OrientationError as exc:
        errors["orientation"] = str(exc)
    cleaned["radius_m"], radius_error = _parse_radius(v["radius_m"], needs_radius)
    if radius_error:
        errors["radius_m"] = radius_error
    if v["kind"] not in RUN_KINDS:
        errors["kind"] = f"Expected one of {', '.join(RUN_KINDS)}."
    if "station" not in errors and "profile" not in errors:
        _check_references(session, form, needs_radius, may_override)
    return form


def choices(session: Session, hub) -> dict[str, Any]:
    online = hub.online_stations() if hub is not None else {}
    station_rows = [(s.name, s.name in online, (online.get(s.name) or {}).get("active_run_id"))
                    for s in stations.list_stations(session) if not s.revoked]
    return {"stations": station_rows, "profiles": profiles.list_profiles(session),
            "orientations": COMMON_ORIENTATIONS, "kinds": RUN_KINDS}


def form_feedback(session: Session, form: StartForm) -> dict[str, Any]:
    """The serial line of a rendered form; a refused serial's message is the field's error."""
    if form.errors.get("device_serial"):
        return {"state": "empty"}
    return serial_feedback(session, form.values["device_serial"])


def serial_feedback(session: Session, text: str) -> dict[str, Any]:
    """What the form says under the serial field as soon as it is scanned or typed."""
    if not text.strip():
        return {"state": "empty"}
    try:
        serial = devices.normalise_serial(text)
    except ServiceError as exc:
        return {"state": "invalid", "message": exc.message}
    try:
        device = devices.get_device(session, serial)
    except NotFound:
        return {"state": "new", "serial": serial}
    try:
        plan = unit_calibrations.plan_state(session, device)
    except Invalid:
        plan = None   # a model without a calibration plan: nothing to propose
    return {"state": "known", "serial": serial, "device": device, "run_count": len(device.runs),
            "plan_complete": plan.complete if plan else None,
            "next": plan.next_item if plan else None}
