"""What a capture is asked for and what it gives back: the request (validated), each
step as it is filed, the result, and the run directory's header for the request."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.devices.interfaces import PacketCounts
from app.contracts.channels import CHANNELS
from app.contracts.orientation import Mount
from app.contracts.profiles import Profile, check_radius, get_profile
from app.contracts.version import software_version


@dataclass(frozen=True)
class CaptureRequest:
    profile: str
    device_serial: str
    orientation: str = "+z"
    radius_m: float | None = None
    operator: str = ""
    station: str = ""
    run_id: str | None = None
    device_model: str = "tyndall-imu-v3"
    settle_s: float = 0.25


@dataclass(frozen=True)
class CapturedStep:
    index: int
    commanded_rate_dps: float
    t_s: np.ndarray             # WIMU time since the run's first sample
    table_rate_dps: np.ndarray  # the rate the controller last reported when the sample came
    codes: np.ndarray           # int32, (samples, channels) in CHANNELS order
    file: Path


@dataclass(frozen=True)
class CaptureResult:
    outcome: str                # "completed" | "aborted" | "error"
    reason: str | None
    steps: int
    run_dir: Path
    counts: PacketCounts        # this run's packets only


def validate_request(request: CaptureRequest) -> tuple[Profile, Mount]:
    """The request's profile and mount; ValueError saying what was expected if it is bad."""
    profile = get_profile(request.profile)
    mount = Mount.parse(request.orientation)
    if not request.device_serial.strip():
        raise ValueError("device_serial is empty: expected the serial number on the unit")
    if not (math.isfinite(request.settle_s) and request.settle_s >= 0):
        raise ValueError(f"settle_s must be a number of seconds >= 0, got {request.settle_s!r}")
    if profile.needs_radius:
        check_radius(profile.name, request.radius_m)
    return profile, mount


def run_header(request: CaptureRequest, profile: Profile, mount: Mount,
               sample_rate_hz: float, *, run_id: str, steps_total: int, started_at: str
               ) -> dict:
    """The run directory's header as the run starts (app.contracts.rundir)."""
    stimulus = profile.stimulus
    # The azimuth validation integrates the gyro on the up axis, like a rate test.
    axis, sign = mount.aligned("centripetal" if stimulus == "centripetal" else "rate")
    return {
        "device_serial": request.device_serial,
        "device_model": request.device_model,
        "stimulus": stimulus,
        "radius_m": request.radius_m if stimulus == "centripetal" else None,
        "centripetal_sign": sign if stimulus == "centripetal" else None,
        "sample_rate_hz": sample_rate_hz,
        "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS],
        "orientation": str(mount),
        "aligned_axis": axis,
        "aligned_sign": sign,
        "profile": profile.name,
        "program": profile.program,
        "steps_total": steps_total,
        "settle_s": request.settle_s,
        "station": request.station,
        "operator": request.operator,
        "run_id": run_id,
        "started_at": started_at,
        "finished_at": None,
        "outcome": None,
        "reason": None,
        "software_version": software_version(),
    }
