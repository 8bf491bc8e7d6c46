"""The test profiles the agent knows: program, stimulus, radius need, and step table.

The step tables live once, in the controller's stored programs (agent.sim.programs, which
mirror the programs stored in the lab's NSC-1S); a profile reads its table from there, so the
program the table runs and the steps the agent and server expect cannot disagree. The
accelerometer program computes its rates from the controller variable RADIUS, which the
capture sets before `EXEC acctst`; `Profile.steps(radius_m)` computes the same table.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from agent.sim.programs import STORED_PROGRAMS, STORED_VARIABLES

# The controller variable the acctst program reads its radius from (metres).
RADIUS_VARIABLE = "RADIUS"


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


@dataclass(frozen=True)
class Profile:
    name: str
    program: str            # the controller's stored program, started with `EXEC <program>`
    stimulus: str           # "rate" | "centripetal" | "azimuth" (agent.rundir.STIMULI)
    needs_radius: bool

    @property
    def description(self) -> str:
        return " ".join((STORED_PROGRAMS[self.program].__doc__ or "").split())

    def steps(self, radius_m: float | None = None) -> tuple[PlannedStep, ...]:
        """The step table a run of this profile executes (at `radius_m` if it needs one)."""
        variables = dict(STORED_VARIABLES)
        if self.needs_radius:
            variables[RADIUS_VARIABLE] = check_radius(self.name, radius_m)
        program = STORED_PROGRAMS[self.program](variables)
        return tuple(PlannedStep(step.value, step.dwell_s) if step.command == "SLEW"
                     else PlannedStep(0.0, step.dwell_s, step.value)
                     for step in program.steps)

    def as_dict(self) -> dict:
        """JSON-ready form with the nominal step table, for the server's profiles table.

        A profile that needs a radius shows its table at the controller's power-up RADIUS.
        """
        nominal_radius_m = STORED_VARIABLES[RADIUS_VARIABLE] if self.needs_radius else None
        return {**asdict(self), "description": self.description,
                "nominal_radius_m": nominal_radius_m,
                "steps": [asdict(step) for step in self.steps(nominal_radius_m)]}


def check_radius(profile_name: str, radius_m: float | None) -> float:
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"profile {profile_name!r} needs the mounting radius: expected a "
                         f"positive number of metres, got {radius_m!r}")
    return float(radius_m)


PROFILES: dict[str, Profile] = {p.name: p for p in (
    Profile("gyrtst2p", "gyrtst2p", "rate", False),
    Profile("gyrfine", "gyrfine", "rate", False),
    Profile("acctst", "acctst", "centripetal", True),
    Profile("azimuth", "azimuth", "azimuth", False),
    Profile("quick", "quick", "rate", False),
)}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; expected one of "
                         f"{', '.join(PROFILES)}") from None
