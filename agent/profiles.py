"""The test profiles the agent knows, and their step tables: the one place the numbers live.

A profile names the controller's stored program, the stimulus it applies and its step table.
The simulated controller generates its stored programs from these tables, and the server seeds
its profiles table from `PROFILES`, so the program the table runs and the profile the agent
reports cannot disagree.

The accelerometer profile's rates depend on the mounting radius: its step table is a function
of the radius, and the controller computes the same table from a radius variable set before
`EXEC acctst` (docs/turntable-status.md).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

STANDARD_GRAVITY_MPS2 = 9.80665
# The turntable's rate limit, the paper's gyro test range (HR-4700 motor, NSC-1S controller).
TABLE_MAX_RATE_DPS = 2500.0
# ADXL345 in its +-2 g range: the accelerometer test climbs to this centripetal acceleration.
ACCTST_FULL_SCALE_G = 2.0
ACCTST_LEVELS = 20
# The radius the server's nominal acctst table is shown for; a run uses its own radius.
ACCTST_NOMINAL_RADIUS_M = 0.1


@dataclass(frozen=True)
class Step:
    """One step of a program: ramp to `rate_dps`, then hold it (or pause) for `dwell_s`.

    For the azimuth program a step is a position move to `stop_angle_deg` at the slew rate
    `rate_dps` (signed in the direction of travel), then a pause of `dwell_s` at rest.
    """

    rate_dps: float
    dwell_s: float
    stop_angle_deg: float | None = None


@dataclass(frozen=True)
class Profile:
    name: str
    program: str            # the controller's stored program, started with `EXEC <program>`
    stimulus: str           # "rate" | "centripetal" | "azimuth" (agent.rundir.STIMULI)
    needs_radius: bool
    accel_dps2: float       # the controller's ACCL/DECL for the program's ramps
    description: str
    nominal_steps: tuple[Step, ...]

    def steps(self, radius_m: float | None = None) -> tuple[Step, ...]:
        """The step table a run with this radius executes."""
        if self.needs_radius:
            if radius_m is None:
                raise ValueError(f"profile {self.name!r} needs a radius in metres")
            return acctst_steps(radius_m)
        return self.nominal_steps

    def as_dict(self) -> dict:
        """JSON-ready form, for the server's profiles table and the run header."""
        return asdict(self)


def _staircase(limit_dps: float, increment_dps: float, dwell_s: float) -> tuple[Step, ...]:
    """Zero-rate dwell, -limit up to +limit skipping zero, zero-rate dwell (the paper's shape)."""
    count = round(limit_dps / increment_dps)
    rates = [increment_dps * k for k in range(-count, count + 1) if k != 0]
    return tuple(Step(rate, dwell_s) for rate in [0.0, *rates, 0.0])


def acctst_steps(radius_m: float, full_scale_g: float = ACCTST_FULL_SCALE_G,
                 levels: int = ACCTST_LEVELS, dwell_s: float = 3.0) -> tuple[Step, ...]:
    """Positive rates whose centripetal w^2 r climbs in equal parts from 0 to full scale.

    Equal steps in acceleration, not in rate, so the fit sees evenly spread stimuli. Rates
    above the table's limit are capped there (a small radius cannot reach full scale).
    """
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be a positive number of metres, got {radius_m!r}")
    steps = []
    for k in range(levels + 1):
        accel_mps2 = full_scale_g * STANDARD_GRAVITY_MPS2 * k / levels
        rate_dps = math.degrees(math.sqrt(accel_mps2 / radius_m))
        steps.append(Step(round(min(rate_dps, TABLE_MAX_RATE_DPS), 3), dwell_s))
    return tuple(steps)


# The paper's validation: azimuths 0-180-0-360-180-0 degrees (its Table III reads steps 2, 4, 6).
_AZIMUTH_STOPS_DEG = (0.0, 180.0, 0.0, 360.0, 180.0, 0.0)
_AZIMUTH_SLEW_DPS = 90.0


def _azimuth_steps(pause_s: float = 2.0) -> tuple[Step, ...]:
    steps, angle_deg = [], 0.0
    for stop_deg in _AZIMUTH_STOPS_DEG:
        direction = math.copysign(1.0, stop_deg - angle_deg) if stop_deg != angle_deg else 0.0
        steps.append(Step(direction * _AZIMUTH_SLEW_DPS, pause_s, stop_deg))
        angle_deg = stop_deg
    return tuple(steps)


PROFILES: dict[str, Profile] = {p.name: p for p in (
    Profile("gyrtst2p", "gyrtst2p", "rate", False, 100.0,
            "The paper's Gyro Test 2P: -2500 to +2500 deg/s in 50 steps of 100 deg/s, 3 s "
            "dwell each, with a zero-rate dwell at the start and end (about 5 minutes).",
            _staircase(2500.0, 100.0, 3.0)),
    Profile("gyrfine", "gyrfine", "rate", False, 100.0,
            "Fine gyro test for the +-440 deg/s (4.5X) outputs: -500 to +500 deg/s in 25 deg/s "
            "steps, 3 s dwell, zero-rate dwell at the start and end.",
            _staircase(500.0, 25.0, 3.0)),
    Profile("acctst", "acctst", "centripetal", True, 100.0,
            f"Accelerometer test at a radius: positive rates only, centripetal acceleration in "
            f"{ACCTST_LEVELS} equal parts from 0 to {ACCTST_FULL_SCALE_G:g} g, 3 s dwell.",
            acctst_steps(ACCTST_NOMINAL_RADIUS_M)),
    Profile("azimuth", "azimuth", "azimuth", False, 100.0,
            "Azimuth validation: position moves 0-180-0-360-180-0 degrees at 90 deg/s with a "
            "2 s pause at each stop; every sample is recorded for integration.",
            _azimuth_steps()),
    Profile("quick", "quick", "rate", False, 500.0,
            "Short gyro test for demos and tests: 0, -300, -150, +150, +300, 0 deg/s, 2 s dwell.",
            tuple(Step(rate, 2.0) for rate in (0.0, -300.0, -150.0, 150.0, 300.0, 0.0))),
)}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; expected one of "
                         f"{', '.join(PROFILES)}") from None
