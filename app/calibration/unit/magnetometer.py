"""The magnetometer: hard iron and soft iron from Earth's field seen from every mounting.

Every rate run turns the unit through Earth's field about its up axis, so the raw samples of
the plan lie on an ellipsoid: (raw - h)' A (raw - h) = 1. An algebraic least-squares fit of
the quadric gives the centre h (hard iron) and the shape A; S = F sqrtm(A) maps it onto a
sphere of radius F, the plan's local field (the ellipsoid fixes the shape, never the scale).

A symmetric S leaves the corrected field rotated against the unit's axes. The mountings fix
that rotation: in a run with up axis u, the field's component along u is the same in every
run (the vertical field V), and the circle the run traces is centred on V u. The circle
centres c_m (per run, by the least-variance direction of its corrected samples) then give
the rotation by Wahba's problem (SVD); the sign of V is taken as the one whose rotation is
nearest the identity (the chip is mounted nearly square). With fewer than two rotation axes
the symmetric S is kept (`aligned_to_unit_axes` False).

Saturation: the HMC5843 reads -4096 on overflow and clips at -2048 / 2047; a sample with any
axis there is left out and counted.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.contracts.unit_calibration import Magnetometer

from ..datasheet import MAG_OVERFLOW_CODE, MAG_RAILS
from .triads import _matrix, _vector

# Enough samples for the 9 quadric terms many times over; the fit's cost grows with them.
MAX_SAMPLES = 60000
MIN_SAMPLES = 50


@dataclass(frozen=True)
class MagRun:
    up: np.ndarray          # (3,) unit vector of the run's up axis, unit frame
    codes: np.ndarray       # (n, 3) raw magnetometer codes of its steps


def _clean(codes: np.ndarray) -> tuple[np.ndarray, int]:
    bad = np.any((codes == MAG_OVERFLOW_CODE) | (codes <= MAG_RAILS[0])
                 | (codes >= MAG_RAILS[1]), axis=1)
    return codes[~bad].astype(np.float64), int(bad.sum())


def _ellipsoid(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, A) with (p - centre)' A (p - centre) = 1 fitted algebraically."""
    scale = float(np.abs(points).max()) or 1.0
    x, y, z = (points / scale).T
    design = np.column_stack((x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z,
                              2 * x, 2 * y, 2 * z))
    # Normal equations, not lstsq's SVD: 9 columns of points scaled into [-1, 1] are well
    # conditioned, and the SVD of 60 000 rows was a quarter of the whole unit fit's time.
    v = np.linalg.solve(design.T @ design, design.sum(axis=0))
    quad = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    centre = -np.linalg.solve(quad, v[6:9])
    k = 1.0 + centre @ quad @ centre
    if not np.all(np.linalg.eigvalsh(quad / k) > 0):
        raise ValueError("magnetometer samples do not lie on an ellipsoid (too few "
                         "orientations, or a field that is not Earth's)")
    return centre * scale, quad / k / scale ** 2


def _sqrtm(symmetric: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh(symmetric)
    root: np.ndarray = (vectors * np.sqrt(values)) @ vectors.T
    return root


def _rotation(runs: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """R with R (corrected field) in unit axes, from each run's (up, corrected samples)."""
    centres, ups = [], []
    for up, field in runs:
        if field.shape[0] < MIN_SAMPLES:
            continue
        mean = field.mean(axis=0)
        _, vectors = np.linalg.eigh(np.cov(field.T))
        normal = vectors[:, 0]                      # least variance: the rotation axis
        centres.append(normal * (normal @ mean))
        ups.append(up)
    if len(ups) < 2 or np.linalg.matrix_rank(np.array(ups)) < 2:
        return None
    best: np.ndarray | None = None
    for sign in (1.0, -1.0):
        # min sum |R c_m - V u_m|^2 over rotations R: SVD of sum (sign u_m) c_m'.
        u, _, vt = np.linalg.svd(sum(sign * np.outer(up, c) for up, c in
                                     zip(ups, centres, strict=True)))
        d = np.diag([1.0, 1.0, np.linalg.det(u @ vt)])
        candidate = u @ d @ vt
        if best is None or np.trace(candidate) > np.trace(best):
            best = candidate
    return best


def fit_magnetometer(channels: tuple[str, str, str], runs: Sequence[MagRun],
                     field_gauss: float) -> Magnetometer:
    cleaned = [_clean(run.codes) for run in runs]
    points = np.concatenate([c for c, _ in cleaned]) if cleaned else np.zeros((0, 3))
    saturated = sum(n for _, n in cleaned)
    if points.shape[0] < MIN_SAMPLES:
        raise ValueError(f"magnetometer: {points.shape[0]} unsaturated samples; expected at "
                         f"least {MIN_SAMPLES} from the rotations")
    stride = max(1, points.shape[0] // MAX_SAMPLES)
    centre, quad = _ellipsoid(points[::stride])
    soft = field_gauss * _sqrtm(quad)
    rotation = _rotation([(run.up, (c - centre) @ soft.T)
                          for run, (c, _) in zip(runs, cleaned, strict=True)])
    if rotation is not None:
        soft = rotation @ soft
    magnitude = np.linalg.norm((points - centre) @ soft.T, axis=1)
    spread_pct = float(100 * np.sqrt(np.mean((magnitude / field_gauss - 1) ** 2)))
    return Magnetometer(channels=channels, hard_iron_lsb=_vector(centre),
                        soft_iron_gauss_per_lsb=_matrix(soft), field_gauss=field_gauss,
                        field_spread_pct=spread_pct, samples_used=int(points.shape[0]),
                        samples_saturated=saturated,
                        aligned_to_unit_axes=rotation is not None)
