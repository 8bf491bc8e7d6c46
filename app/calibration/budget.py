"""GUM uncertainty budgets of a channel's sensitivity and zero offset (docs/calibration.md).

Type A is the drift fit's standard error (Birge-scaled when the fit is poor). Type B comes from
the station's settings, each a standard uncertainty, read from run.json (the station writes
them) or, when absent, STATION_DEFAULTS:

- `radius_tolerance_m` (centripetal runs): x = w^2 r / g0 is proportional to r, so the
  sensitivity's relative uncertainty is u(r) / r (the figure `radius` reports too);
- `rate_accuracy_ppm`: the table's mean rate over a dwell against its commanded rate (the
  stepper's clock); x is proportional to the rate for a rate run, to its square at a radius;
- `alignment_deg`: the mounting's tilt of the sensing axis off the stimulus axis. The
  response scales by cos(theta), a relative error of theta^2 / 2; at a radius a tilt also puts
  g sin(theta) on the horizontal (inward) axis, an offset of |S| sin(theta) lsb.

Components are independent (a rate error and a radius error share nothing), so the combined
standard uncertainty is their root sum of squares; expanded = k u_c with k = COVERAGE_FACTOR.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from app.contracts.calibration import Budget, BudgetComponent, Estimate

COVERAGE_FACTOR = 2.0
STATION_DEFAULTS: dict[str, float] = {"radius_tolerance_m": 0.5e-3, "rate_accuracy_ppm": 50.0,
                                      "alignment_deg": 0.5}


def station_settings(header: Mapping[str, Any],
                     radius_tolerance_m: float | None = None) -> dict[str, float]:
    """The budget's station settings: an explicit radius tolerance, else run.json, else the
    defaults. A value that is not a non-negative number is refused, naming the key."""
    settings = dict(STATION_DEFAULTS)
    for key in STATION_DEFAULTS:
        value = header.get(key)
        if value is None:
            continue
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"run.json {key} {value!r}: expected a non-negative number")
        settings[key] = float(value)
    if radius_tolerance_m is not None:
        settings["radius_tolerance_m"] = float(radius_tolerance_m)
    return settings


def _budget(quantity: str, unit: str, components: list[BudgetComponent]) -> Budget:
    combined = math.sqrt(math.fsum(c.standard_uncertainty ** 2 for c in components))
    return Budget(quantity=quantity, unit=unit, components=tuple(components),
                  combined_standard=combined, coverage_factor=COVERAGE_FACTOR,
                  expanded=COVERAGE_FACTOR * combined)


def channel_budgets(stimulus: str, sensitivity: Estimate, offset: Estimate, unit: str,
                    settings: Mapping[str, float],
                    radius_m: float | None) -> tuple[Budget, Budget]:
    """(sensitivity budget, zero-offset budget) of an aligned channel."""
    s_abs = abs(sensitivity.value)
    theta_rad = math.radians(settings["alignment_deg"])
    rate_power = 2 if stimulus == "centripetal" else 1
    sens = [BudgetComponent("fit (Type A)", "A", sensitivity.stderr,
                            "generalised least squares with the bias walk"),
            BudgetComponent("table rate accuracy", "B",
                            s_abs * rate_power * settings["rate_accuracy_ppm"] * 1e-6,
                            f"station setting rate_accuracy_ppm = "
                            f"{settings['rate_accuracy_ppm']:g}"),
            BudgetComponent("mounting alignment", "B", s_abs * theta_rad ** 2 / 2,
                            f"station setting alignment_deg = {settings['alignment_deg']:g}")]
    off = [BudgetComponent("fit (Type A)", "A", offset.stderr,
                           "bias averaged over the run, with the walk")]
    if stimulus == "centripetal" and radius_m:
        sens.insert(1, BudgetComponent(
            "centripetal radius", "B", s_abs * settings["radius_tolerance_m"] / radius_m,
            f"station setting radius_tolerance_m = {settings['radius_tolerance_m']:g} "
            f"at radius {radius_m:g} m"))
        off.append(BudgetComponent("mounting alignment (gravity on the inward axis)", "B",
                                   s_abs * math.sin(theta_rad),
                                   f"station setting alignment_deg = "
                                   f"{settings['alignment_deg']:g}"))
    return (_budget("sensitivity", f"lsb/({unit})", sens),
            _budget("zero_offset_lsb", "lsb", off))
