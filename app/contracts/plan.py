"""The calibration plan of a device model: the mountings and profiles a complete unit needs.

Data, shared by the engine (which refuses to fit an incomplete unit), the server (the device
page's completeness matrix, the start form's next mounting) and the docs. A plan is a list of
items; each item is one mounting with one kind of stimulus, the profiles whose run satisfies
it (the first is the one proposed), and the channels it informs. One run can satisfy several
items: a `unitrate` run at +z up is both "+z up on the 440 range" and "+z up on the 2000
range", since every gyro output is sampled in every run.

Matching a run to an item (`satisfies`): the same stimulus kind, one of the item's profiles,
and the same mounting — the up axis for a run at the centre (rate, static), up and inward
for a centripetal run. Only completed calibration or re-run runs count (the caller filters).
An item may ask for a mounting a second time (`occurrence` 2): only a second, distinct run at
that mounting satisfies it (`coverage`).

The plan for the Tyndall WIMU (docs/calibration.md, "The unit model"):
- six static positions, +-1 g on each axis: the accelerometer's bias, scale and misalignment,
  and with the rate runs the gyros' g-sensitivity; then +x, +y and +z up again, each after
  its axis's down runs. The accelerometer's bias walks while the operator re-mounts the unit
  (~40 s a time, unseen by any estimator); a position seen before and after the opposite one
  brackets that walk (Monte Carlo: its misalignment 2.07e-4 -> 1.69e-4 rms, bench unit);
- a rate run with each axis up and down, covering both gyro ranges: scale, misalignment,
  g-sensitivity and bias of each gyro triad; the magnetometer sees Earth's field rotate;
- three centripetal runs, one per accelerometer axis inward: its range and linearity.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

from app.contracts.channels import CHANNEL_NAMES
from app.contracts.orientation import Mount
from app.contracts.profiles import get_profile

ACC = tuple(n for n in CHANNEL_NAMES if n.startswith("acc_"))
GYRO_440 = tuple(n for n in CHANNEL_NAMES if n.startswith("gyro_") and n.endswith("_440"))
GYRO_2000 = tuple(n for n in CHANNEL_NAMES if n.startswith("gyro_") and n.endswith("_2000"))
MAG = tuple(n for n in CHANNEL_NAMES if n.startswith("mag_"))
RunKey = TypeVar("RunKey")  # a run's id: the server's integer, or a run directory's own


@dataclass(frozen=True)
class PlanItem:
    key: str                       # stable id, e.g. "rate:+y:2000"
    need: str                      # what is missing, in words: "+y up on the 2000 range"
    stimulus: str                  # "rate" | "static" | "centripetal"
    orientation: str               # normalised Mount text, e.g. "+y,+x"
    profiles: tuple[str, ...]      # runs of these profiles satisfy it; the first is proposed
    calibrates: tuple[str, ...]    # the channels it informs (rows of the completeness matrix)
    radius_m: float | None = None  # proposed mounting radius (centripetal)
    occurrence: int = 1            # 2: a second, distinct run at this mounting

    def satisfies(self, stimulus: str, profile: str, orientation: str) -> bool:
        """Whether a completed run with these header fields fulfils this item."""
        if stimulus != self.stimulus or profile not in self.profiles:
            return False
        try:
            mount = Mount.parse(orientation)
        except ValueError:
            return False
        mine = Mount.parse(self.orientation)
        same_up = (mount.up_axis, mount.up_sign) == (mine.up_axis, mine.up_sign)
        if self.stimulus != "centripetal":
            return same_up
        return same_up and (mount.inward_axis, mount.inward_sign) == (mine.inward_axis,
                                                                        mine.inward_sign)


@dataclass(frozen=True)
class CalibrationPlan:
    name: str
    device_model: str
    items: tuple[PlanItem, ...]
    # |B| of the lab's geomagnetic field (a geomagnetic model for the site; Cork: 0.49 G):
    # the magnetometer's ellipsoid fit gives its shape, this gives its scale.
    local_field_gauss: float

    def item(self, key: str) -> PlanItem:
        for item in self.items:
            if item.key == key:
                return item
        raise KeyError(f"plan {self.name!r} has no item {key!r}")

    def coverage(self, runs: Sequence[tuple[RunKey, str, str, str]]
                 ) -> dict[str, tuple[RunKey, ...]]:
        """Per item key, the ids of the runs that satisfy it, from runs given oldest first as
        (id, stimulus, profile, orientation). An item's n-th occurrence takes the satisfying
        runs from the n-th on: a repeat is never the same run as the first time."""
        return {item.key: tuple(run_id for run_id, *fields in runs
                                if item.satisfies(*fields))[item.occurrence - 1:]
                for item in self.items}

    def runs(self) -> tuple[tuple[str, str, float | None, tuple[str, ...]], ...]:
        """The runs that complete the plan, in order: (profile, orientation, radius_m, keys).

        Consecutive items at one mounting that one profile satisfies are one run; a repeat
        (occurrence 2) is always a run of its own.
        """
        planned: list[tuple[str, str, float | None, tuple[str, ...]]] = []
        for item in self.items:
            if planned and item.occurrence == 1:
                profile, orientation, radius_m, keys = planned[-1]
                last = self.item(keys[-1])
                if (profile in item.profiles and last.stimulus == item.stimulus
                        and item.satisfies(last.stimulus, profile, orientation)):
                    planned[-1] = (profile, orientation, radius_m, (*keys, item.key))
                    continue
            planned.append((item.profiles[0], item.orientation, item.radius_m, (item.key,)))
        return tuple(planned)

    def table_time_s(self) -> float:
        """Turntable time of the plan's runs (ramps, settling, dwells; re-mounting not counted)."""
        return sum(get_profile(profile).table_time_s(radius_m)
                   for profile, _, radius_m, _ in self.runs())


def _tyndall_plan() -> CalibrationPlan:
    items: list[PlanItem] = []
    static_informs = ACC + GYRO_440 + GYRO_2000
    for axis in "zxy":
        for up in (f"+{axis}", f"-{axis}"):
            orientation = str(Mount.parse(up))
            items.append(PlanItem(f"static:{up}", f"{up} up at rest (static position)",
                                  "static", orientation, ("static",), static_informs))
            items.append(PlanItem(f"rate:{up}:440", f"{up} up on the 440 range", "rate",
                                  orientation, ("unitrate", "gyrtst2p", "gyrfine"),
                                  GYRO_440 + MAG))
            items.append(PlanItem(f"rate:{up}:2000", f"{up} up on the 2000 range", "rate",
                                  orientation, ("unitrate", "gyrtst2p"), GYRO_2000 + MAG))
        items.append(PlanItem(f"static:+{axis}:again",
                              f"+{axis} up at rest again (a second static run, after -{axis})",
                              "static", str(Mount.parse(f"+{axis}")), ("static",),
                              static_informs, occurrence=2))
    for orientation in ("+z,+x", "+x,+y", "+y,+z"):
        inward = orientation.split(",")[1]
        items.append(PlanItem(f"centripetal:{orientation}",
                              f"{inward} inward at a radius ({orientation.split(',')[0]} up)",
                              "centripetal", orientation, ("acctst",), ACC, radius_m=0.1))
    return CalibrationPlan("tyndall-unit/1", "tyndall-imu-v3", tuple(items),
                           local_field_gauss=0.49)


PLANS: dict[str, CalibrationPlan] = {plan.device_model: plan for plan in (_tyndall_plan(),)}


def plan_for(device_model: str | None) -> CalibrationPlan:
    """The plan of a device model; ValueError naming the models that have one."""
    try:
        return PLANS[device_model or ""]
    except KeyError:
        raise ValueError(f"device model {device_model!r} has no calibration plan; plans "
                         f"exist for: {', '.join(PLANS)}") from None
