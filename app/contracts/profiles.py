"""The test profiles: which stored program each runs, its stimulus, and its step table.

A profile's step table is data the agent, the server and the engine share: the steps the
controller's stored program executes, in order (the program sources the lab uploads run the
same table; the simulator interprets those sources). The accelerometer profile computes its
rates from the controller variable RADIUS, which the capture sets before `EXEC acctst`;
`Profile.steps(radius_m)` computes the same table.

Values are in the controller's user units with the stored programs' MUNIT: degrees, deg/s.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from app.contracts.units import STANDARD_GRAVITY_M_S2

# The controller variable the acctst program reads its radius from (metres).
RADIUS_VARIABLE = "RADIUS"
# User variables the stored programs declare (VAR), with their power-up values.
PROGRAM_VARIABLES: dict[str, float] = {
    RADIUS_VARIABLE: 0.1,  # acctst: mounting radius of the accelerometer, metres
    "GMAX": 2.5,           # acctst: top centripetal acceleration, g (ADXL345 at +-2 g saturates)
}
# What the stored programs set before their first step: the ramp's acceleration, the wait
# after arrival for the transient to die down, and the speed of position (MOVA) moves.
PROGRAM_ACCEL_DPS2 = 1000.0
PROGRAM_SETTLE_S = 0.5
PROGRAM_MOVE_RATE_DPS = 90.0
# A static position's dwell: the accelerometer's and the gyros' levels at +-1 g (unit plan).
STATIC_DWELL_S = 12.0


@dataclass(frozen=True)
class PlannedStep:
    """One step as the run records it.

    A rate step holds `commanded_rate_dps` for `dwell_s` (after the ramp and the
    controller's settle time). An azimuth step moves to `stop_angle_deg` and pauses there for
    `dwell_s`; the controller reports a commanded rate of 0 for it (a position move).
    """

    commanded_rate_dps: float
    dwell_s: float
    stop_angle_deg: float | None = None


StepTable = Callable[[Mapping[str, float]], tuple[PlannedStep, ...]]


def _rate_table(rates_dps: list[float], dwell_s: float, zero_dwell_s: float
                ) -> tuple[PlannedStep, ...]:
    """A rate staircase framed by zero-rate dwells (noise and Allan-variance data)."""
    return (PlannedStep(0.0, zero_dwell_s),
            *(PlannedStep(float(rate), dwell_s) for rate in rates_dps),
            PlannedStep(0.0, zero_dwell_s))


def gyrtst2p(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """The paper's gyro test: -2500..+2500 deg/s in 50 steps of 100 deg/s (0 is the frame)."""
    rates_dps = [float(rate) for rate in range(-2500, 2501, 100) if rate != 0]
    return _rate_table(rates_dps, dwell_s=3.0, zero_dwell_s=10.0)


def gyrfine(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """Fine gyro profile for the +-440 deg/s outputs: -500..+500 deg/s in 41 steps of 25."""
    return _rate_table([float(rate) for rate in range(-500, 501, 25)], dwell_s=3.0,
                       zero_dwell_s=10.0)


def acctst(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """Centripetal staircase at RADIUS metres: 20 steps equally spaced in g, up to GMAX g."""
    radius_m, gmax_g = variables[RADIUS_VARIABLE], variables["GMAX"]
    if not (radius_m > 0 and gmax_g > 0):
        raise ValueError(f"acctst needs RADIUS > 0 m and GMAX > 0 g, got {radius_m}, {gmax_g}")
    n_steps = 20
    rates_dps = [
        math.degrees(math.sqrt(k / n_steps * gmax_g * STANDARD_GRAVITY_M_S2 / radius_m))
        for k in range(1, n_steps + 1)
    ]
    return _rate_table(rates_dps, dwell_s=3.0, zero_dwell_s=10.0)


def azimuth(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """The paper's Table III validation: stops at 0, 180, 0, 360, 180, 0 degrees, 2 s each."""
    stops_deg = (0.0, 180.0, 0.0, 360.0, 180.0, 0.0)
    return tuple(PlannedStep(0.0, 2.0, angle) for angle in stops_deg)


def unitrate(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """Unit-plan rate run, both gyro ranges at once: -2200..+2200 deg/s in 26 steps, 2 s each
    (dense inside the 440 output's range, sparse out to the 2000 output's)."""
    magnitudes_dps = (25, 50, 100, 150, 200, 300, 400, 500, 700, 1000, 1400, 1800, 2200)
    rates_dps = [-float(r) for r in reversed(magnitudes_dps)] + [float(r) for r in magnitudes_dps]
    return _rate_table(rates_dps, dwell_s=2.0, zero_dwell_s=5.0)


def static(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """One static position: the table at rest for one 12 s dwell (re-mount between positions)."""
    return (PlannedStep(0.0, STATIC_DWELL_S),)


def interleaved(rates_dps: list[float], zero_every: int) -> list[float]:
    """Magnitudes in the order given, each as a +/- pair (alternating which sign leads), with a
    return to zero after every `zero_every` pairs: neighbouring steps in time are far apart in
    rate, so a drift in time does not line up with the stimulus (a monotonic staircase turns
    drift straight into slope), and the zero dwells follow the bias through the run."""
    order: list[float] = []
    for k, rate in enumerate(rates_dps):
        order += [rate, -rate] if k % 2 == 0 else [-rate, rate]
        if (k + 1) % zero_every == 0 and k + 1 < len(rates_dps):
            order.append(0.0)
    return order


def gyrdrift(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """gyrfine's rates (+-25..+-500 deg/s, 3 s each) as interleaved +/- pairs with a 3 s return
    to zero after every 4 pairs, framed by 10 s zero dwells."""
    order = interleaved([float(r) for r in range(25, 501, 25)], zero_every=4)
    return (PlannedStep(0.0, 10.0),
            *(PlannedStep(rate, 3.0) for rate in order),
            PlannedStep(0.0, 10.0))


# The designed table (bench/bench_steps.py): with the bias walking, the sensitivity is best
# read from +/- pairs at the top of the linear range, each pair short enough that the walk
# between its halves stays below the white noise of its means; a few lower rates keep the
# linear range and its nonlinearity measurable, and returns to zero follow the bias.
DESIGNED_TOP_DPS = 400.0
DESIGNED_LOW_DPS = (100.0, 200.0, 300.0)


def gyrdesgn(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """Designed against drift, within gyrfine's table time: +-100, +-200, +-300 deg/s once and
    +-400 deg/s thirteen times as interleaved pairs of 3 s, a 3 s return to zero after every 4
    pairs, framed by 10 s zero dwells."""
    magnitudes = [DESIGNED_TOP_DPS, *DESIGNED_LOW_DPS, *[DESIGNED_TOP_DPS] * 12]
    order = interleaved(magnitudes, zero_every=4)
    return (PlannedStep(0.0, 10.0), *(PlannedStep(rate, 3.0) for rate in order),
            PlannedStep(0.0, 10.0))


def quick(variables: Mapping[str, float]) -> tuple[PlannedStep, ...]:
    """A short profile for demos and tests."""
    return _rate_table([-300.0, -200.0, -100.0, 100.0, 200.0, 300.0], dwell_s=1.0,
                       zero_dwell_s=2.0)


@dataclass(frozen=True)
class Profile:
    name: str
    program: str            # the controller's stored program, started with `EXEC <program>`
    stimulus: str           # "rate" | "centripetal" | "azimuth" | "static" (rundir.STIMULI)
    needs_radius: bool
    table: StepTable

    def __post_init__(self) -> None:
        # The controller stores a program under a label of 1-8 letters and digits.
        if not (1 <= len(self.program) <= 8 and self.program.isalnum()):
            raise ValueError(f"profile {self.name!r}: program label {self.program!r} is not "
                             "1-8 letters and digits, as the controller's labels must be")

    @property
    def description(self) -> str:
        return " ".join((self.table.__doc__ or "").split())

    def steps(self, radius_m: float | None = None) -> tuple[PlannedStep, ...]:
        """The step table a run of this profile executes (at `radius_m` if it needs one)."""
        variables = dict(PROGRAM_VARIABLES)
        if self.needs_radius:
            variables[RADIUS_VARIABLE] = check_radius(self.name, radius_m)
        return self.table(variables)

    def table_time_s(self, radius_m: float | None = None) -> float:
        """How long the table runs this profile: each step's ramp from the previous rate at
        PROGRAM_ACCEL_DPS2 (a MOVA at PROGRAM_MOVE_RATE_DPS), the settle time and the dwell,
        then the ramp back to rest."""
        total_s, rate_dps, angle_deg = 0.0, 0.0, 0.0
        for step in self.steps(radius_m):
            if step.stop_angle_deg is None:
                total_s += abs(step.commanded_rate_dps - rate_dps) / PROGRAM_ACCEL_DPS2
                rate_dps = step.commanded_rate_dps
            else:
                total_s += abs(step.stop_angle_deg - angle_deg) / PROGRAM_MOVE_RATE_DPS
                angle_deg = step.stop_angle_deg
            total_s += PROGRAM_SETTLE_S + step.dwell_s
        return total_s + abs(rate_dps) / PROGRAM_ACCEL_DPS2

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form with the nominal step table, for the server's profiles table.

        A profile that needs a radius shows its table at the controller's power-up RADIUS.
        """
        nominal_radius_m = PROGRAM_VARIABLES[RADIUS_VARIABLE] if self.needs_radius else None
        return {"name": self.name, "program": self.program, "stimulus": self.stimulus,
                "needs_radius": self.needs_radius, "description": self.description,
                "nominal_radius_m": nominal_radius_m,
                "steps": [asdict(step) for step in self.steps(nominal_radius_m)]}


def check_radius(profile_name: str, radius_m: float | None) -> float:
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"profile {profile_name!r} needs the mounting radius: expected a "
                         f"positive number of metres, got {radius_m!r}")
    return float(radius_m)


PROFILES: dict[str, Profile] = {p.name: p for p in (
    Profile("gyrtst2p", "gyrtst2p", "rate", False, gyrtst2p),
    Profile("gyrfine", "gyrfine", "rate", False, gyrfine),
    Profile("acctst", "acctst", "centripetal", True, acctst),
    Profile("azimuth", "azimuth", "azimuth", False, azimuth),
    Profile("quick", "quick", "rate", False, quick),
    Profile("unitrate", "unitrate", "rate", False, unitrate),
    Profile("static", "static", "static", False, static),
    Profile("gyrdrift", "gyrdrift", "rate", False, gyrdrift),
    Profile("gyrdesgn", "gyrdesgn", "rate", False, gyrdesgn),
)}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; expected one of "
                         f"{', '.join(PROFILES)}") from None
