"""The simulated WIMU's truth (every error parameter of one unit) and its sensor model.

Pure numpy, no I/O except loading and saving the truth JSON. Three pieces:
- `UnitTruth`: the parameters, drawn from a seed or loaded from a truth file.
- `kinematics(...)`: what the table does to the unit (rate, specific force, Earth's field,
  in the unit's own axes).
- `SensorModel(truth, sample_rate_hz, seed).sample(...)`: stimuli → integer codes in
  interfaces.CHANNELS order; `expected_codes(...)` and `UnitTruth.expected_code(...)` are the
  noiseless means, for tests that compare fitted values with the truth.

Transfer of channel c with input x (its sensing-axis stimulus, in the channel's unit):
    code = round(offset + sensitivity*x + cubic*x^3 + temp_coeff*(T - 25 degC)
                 + bias_walk + white_noise + adc_noise), then clipped to the rails
(or replaced by `overflow_code` outside them: the HMC5843 reads -4096 on overflow).
The triad inputs are x = M @ stimulus with M the triad's misalignment/cross-axis matrix
(unit diagonal: scale lives in the sensitivity); the gyros add G @ specific_force.

About 390 lines: the truth, its JSON round trip and the transfer it defines are one model;
kept together so a parameter's draw, its meaning and its use read in one place (splitting
the truth file's I/O out would leave a module of one function).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass

import numpy as np

from agent.devices import wimu_packet
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.orientation import Mount
from app.contracts.units import STANDARD_GRAVITY_M_S2

REFERENCE_TEMP_DEGC = 25.0

# Datasheet figures (docs/hardware.md).
ADC_FULL_SCALE_CODES = 4096
ADC_REFERENCE_V = 2.5
GYRO_ZERO_RATE_V = 1.35
GYRO_ZERO_RATE_LSB = GYRO_ZERO_RATE_V / ADC_REFERENCE_V * ADC_FULL_SCALE_CODES  # 2211.84
GYRO_440_LSB_PER_DPS = 2.27e-3 * ADC_FULL_SCALE_CODES / ADC_REFERENCE_V        # 3.719168
GYRO_2000_LSB_PER_DPS = 0.5e-3 * ADC_FULL_SCALE_CODES / ADC_REFERENCE_V        # 0.8192 (inferred)
ADXL345_2G_LSB_PER_G = 256.0
ADXL345_2G_LSB_PER_G_LIMITS = (230.0, 282.0)
ADXL345_NOISE_G_PER_RTHZ = (290e-6, 290e-6, 430e-6)   # x, y, z
HMC5843_LSB_PER_GAUSS = 1300.0                         # default +-1.0 Ga gain
HMC5843_OVERFLOW_CODE = -4096
# Earth's field near Cork (Tyndall): about 0.49 gauss, inclination about 66 deg.
EARTH_FIELD_GAUSS = 0.49
EARTH_INCLINATION_DEG = 66.0



@dataclass
class ChannelTruth:
    """One output's transfer; x is in the channel's unit (g, deg/s, gauss, degC)."""

    offset_lsb: float                  # mean code at x = 0 and the reference temperature
    sensitivity_lsb_per_unit: float
    cubic_lsb_per_unit3: float         # nonlinearity: cubic * x^3
    noise_density_per_rthz: float      # white noise, channel unit per sqrt(Hz)
    bias_walk_lsb_per_rts: float       # bias random walk, lsb per sqrt(second)
    temp_coeff_lsb_per_degC: float     # offset drift from REFERENCE_TEMP_DEGC
    adc_noise_lsb: float               # ADC transition noise per sample (0 for digital parts)
    rail_min_code: int                 # output saturates here (ADC 0, ADXL345 -512, ...)
    rail_max_code: int
    overflow_code: int | None = None   # if set, out-of-rail reads this code instead of clipping


@dataclass
class UnitTruth:
    """Every parameter of one simulated unit. Matrices are 3x3, rows = sensor x, y, z."""

    serial: str
    unit_id: int
    channels: dict[str, ChannelTruth]                 # keyed by CHANNEL_NAMES (put in order)
    acc_misalignment: np.ndarray
    gyro_misalignment: np.ndarray                     # shared by the 440 and 2000 outputs
    mag_misalignment: np.ndarray
    gyro_g_sensitivity_dps_per_g: np.ndarray
    # The unit warms up after power-on: T(t) = start + rise * (1 - exp(-t / tau)).
    temp_start_degC: float = 22.0
    temp_rise_degC: float = 3.0
    temp_tau_s: float = 600.0
    _MATRICES = ("acc_misalignment", "gyro_misalignment", "mag_misalignment",
                 "gyro_g_sensitivity_dps_per_g")

    def __post_init__(self) -> None:
        if set(self.channels) != set(CHANNEL_NAMES):
            raise ValueError(f"truth channels {sorted(self.channels)}: expected exactly "
                             f"{CHANNEL_NAMES}")
        self.channels = {name: self.channels[name] for name in CHANNEL_NAMES}
        for name in self._MATRICES:
            matrix = np.asarray(getattr(self, name), dtype=float)
            if matrix.shape != (3, 3):
                raise ValueError(f"truth {name} of shape {matrix.shape}: expected 3x3")
            setattr(self, name, matrix)
        if not 0 <= self.unit_id <= 0xFFFF:
            raise ValueError(f"unit_id {self.unit_id!r}: expected 0..65535 (uint16 on the wire)")

    def temperature_degC(self, t_s: np.ndarray) -> np.ndarray:
        t_s = np.asarray(t_s, dtype=float)
        return self.temp_start_degC + self.temp_rise_degC * -np.expm1(-t_s / self.temp_tau_s)

    def expected_code(self, channel_name: str, stimulus, temp_degC=REFERENCE_TEMP_DEGC
                      ) -> np.ndarray:
        """Noiseless mean code of one output for `stimulus` along its own sensing axis.

        Includes offset, sensitivity, cubic, temperature and rails; excludes misalignment,
        g-sensitivity, bias walk, noise and rounding (the model rounds to nearest, so the
        mean is unbiased away from the rails).
        """
        if channel_name not in self.channels:
            raise ValueError(f"channel {channel_name!r}: expected one of {CHANNEL_NAMES}")
        params = _ChannelArrays([self.channels[channel_name]])
        x = np.asarray(stimulus, dtype=float)[..., None]
        temp = np.broadcast_to(np.asarray(temp_degC, dtype=float), x.shape[:-1])[..., None]
        return params.saturate(params.transfer(x, temp))[..., 0]

    # --- JSON -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        data = asdict(self)
        for name in self._MATRICES:
            data[name] = getattr(self, name).tolist()
        data["format"] = "wimucal-unit-truth/1"
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def save(self, path: str | os.PathLike) -> None:
        with open(path, "w", encoding="utf-8") as f:
            f.write(self.to_json() + "\n")

    @classmethod
    def from_json(cls, source: str | os.PathLike | dict) -> UnitTruth:
        """From a dict (as `to_dict` gives) or the path of a truth file."""
        if isinstance(source, dict):
            data = dict(source)
        else:
            with open(source, encoding="utf-8") as f:
                data = json.load(f)
        fmt = data.pop("format", None)
        if fmt != "wimucal-unit-truth/1":
            raise ValueError(f"truth format {fmt!r}: expected 'wimucal-unit-truth/1'")
        try:
            channels = {name: ChannelTruth(**ch) for name, ch in data.pop("channels").items()}
            return cls(channels=channels, **data)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"truth file: {exc}; expected the fields UnitTruth.to_dict() "
                             "writes") from exc

    @classmethod
    def from_seed(cls, seed: int, serial: str | None = None) -> UnitTruth:
        """A unit with realistic spreads, reproducible from `seed`."""
        return _draw_truth(np.random.default_rng(seed), seed, serial)


def _draw_truth(rng: np.random.Generator, seed: int, serial: str | None) -> UnitTruth:
    channels: dict[str, ChannelTruth] = {}
    acc_lo, acc_hi = wimu_packet.CODE_RANGES["acc_x"]
    for axis, noise in zip("xyz", ADXL345_NOISE_G_PER_RTHZ, strict=True):
        # 0 g offset: ADXL345 typ. +-40 mg (x, y), +-80 mg (z); spreads here are assumptions.
        offset_g = rng.normal(0.0, 0.04 if axis == "z" else 0.02)
        sens = float(np.clip(ADXL345_2G_LSB_PER_G * rng.normal(1.0, 0.03),
                             *ADXL345_2G_LSB_PER_G_LIMITS))
        channels[f"acc_{axis}"] = ChannelTruth(
            offset_lsb=offset_g * sens, sensitivity_lsb_per_unit=sens,
            cubic_lsb_per_unit3=_cubic(rng, sens, full_scale=2.0, sd_fraction=0.002),
            noise_density_per_rthz=noise, bias_walk_lsb_per_rts=0.02,
            temp_coeff_lsb_per_degC=rng.normal(0.0, 0.3 if axis == "z" else 0.1),
            adc_noise_lsb=0.0, rail_min_code=acc_lo, rail_max_code=acc_hi)
    # Both outputs of one gyro share its zero-rate error (in deg/s); the 4.5X stage then
    # amplifies it. Table II: 4.5X offsets 2169..2379 lsb, i.e. within about +-45 deg/s.
    zero_rate_dps = np.clip(rng.normal(0.0, 14.0, size=3), -45.0, 45.0)
    for axis, zro in zip("xyz", zero_rate_dps, strict=True):
        # Table II: four of six axes within 3 % of 3.719 lsb/(deg/s), two at about 47 %.
        ratio = rng.uniform(0.46, 0.49) if rng.random() < 1 / 3 else rng.normal(1.0, 0.015)
        sens_440 = GYRO_440_LSB_PER_DPS * ratio
        sens_2000 = GYRO_2000_LSB_PER_DPS * rng.normal(1.0, 0.03)
        for output, sens, full_scale, walk, tempco_sd in (
                ("440", sens_440, 440.0, 0.05, 0.3), ("2000", sens_2000, 2000.0, 0.02, 0.08)):
            channels[f"gyro_{axis}_{output}"] = ChannelTruth(
                offset_lsb=GYRO_ZERO_RATE_LSB + zro * sens + rng.normal(0.0, 3.0),
                sensitivity_lsb_per_unit=sens,
                cubic_lsb_per_unit3=_cubic(rng, sens, full_scale, sd_fraction=0.001),
                # Not public for the IDG-650/ISZ-650: assumed 0.01 deg/s/sqrt(Hz).
                noise_density_per_rthz=0.01, bias_walk_lsb_per_rts=walk,
                temp_coeff_lsb_per_degC=rng.normal(0.0, tempco_sd),
                # A 12-bit microcontroller ADC's transition noise is about half an lsb; it
                # also dithers the quiet plain output, so step means are not stuck on a code.
                adc_noise_lsb=0.5, rail_min_code=0, rail_max_code=ADC_FULL_SCALE_CODES - 1)
    mag_lo, mag_hi = wimu_packet.CODE_RANGES["mag_x"]
    for axis in "xyz":
        sens = HMC5843_LSB_PER_GAUSS * rng.normal(1.0, 0.03)
        channels[f"mag_{axis}"] = ChannelTruth(
            offset_lsb=rng.normal(0.0, 0.05) * sens,      # hard iron of the board (assumed)
            sensitivity_lsb_per_unit=sens,
            cubic_lsb_per_unit3=_cubic(rng, sens, full_scale=1.0, sd_fraction=0.001),
            noise_density_per_rthz=0.5e-3, bias_walk_lsb_per_rts=0.0,
            temp_coeff_lsb_per_degC=0.0, adc_noise_lsb=0.0, rail_min_code=mag_lo,
            rail_max_code=mag_hi,
            overflow_code=HMC5843_OVERFLOW_CODE)
    temp_sens = wimu_packet.TEMP_SENSITIVITY_LSB_PER_DEGC * rng.normal(1.0, 0.01)
    channels["temp"] = ChannelTruth(
        offset_lsb=wimu_packet.TEMP_ZERO_DEGC_CODE + rng.normal(0.0, 1.0) * temp_sens,
        sensitivity_lsb_per_unit=temp_sens, cubic_lsb_per_unit3=0.0,
        noise_density_per_rthz=0.005, bias_walk_lsb_per_rts=0.0, temp_coeff_lsb_per_degC=0.0,
        adc_noise_lsb=0.5, rail_min_code=0, rail_max_code=ADC_FULL_SCALE_CODES - 1)
    return UnitTruth(
        serial=serial if serial is not None else f"SIM{seed:06d}",
        unit_id=int(rng.integers(1, 0xFFFF)),
        channels=channels,
        acc_misalignment=_misalignment(rng),
        gyro_misalignment=_misalignment(rng),
        mag_misalignment=_misalignment(rng),
        # Not public for the IDG-650: assumed 0.1 deg/s per g, any direction.
        gyro_g_sensitivity_dps_per_g=rng.normal(0.0, 0.1, size=(3, 3)),
        temp_start_degC=float(rng.uniform(20.0, 24.0)))


def _cubic(rng: np.random.Generator, sens: float, full_scale: float, sd_fraction: float) -> float:
    # The cubic term's deviation at full scale, as a fraction of the full-scale output.
    return float(rng.normal(0.0, sd_fraction) * sens / full_scale**2)


def _misalignment(rng: np.random.Generator) -> np.ndarray:
    # Cross-axis of about 0.5 % (0.3 deg) per pair: board assembly and die placement.
    matrix = np.eye(3) + rng.normal(0.0, 0.005, size=(3, 3))
    np.fill_diagonal(matrix, 1.0)
    return matrix


class _ChannelArrays:
    """ChannelTruth fields as arrays over channels, for vectorised transfer."""

    def __init__(self, channels: list[ChannelTruth]):
        def column(attr):
            return np.array([getattr(ch, attr) for ch in channels], dtype=float)

        self.offset_lsb = column("offset_lsb")
        self.sensitivity = column("sensitivity_lsb_per_unit")
        self.cubic = column("cubic_lsb_per_unit3")
        self.noise_density = column("noise_density_per_rthz")
        self.bias_walk_lsb_per_rts = column("bias_walk_lsb_per_rts")
        self.temp_coeff = column("temp_coeff_lsb_per_degC")
        self.adc_noise_lsb = column("adc_noise_lsb")
        self.rail_min = column("rail_min_code")
        self.rail_max = column("rail_max_code")
        self.overflows = np.array([ch.overflow_code is not None for ch in channels])
        self.overflow_code = np.array([ch.overflow_code or 0 for ch in channels], dtype=float)

    def transfer(self, x: np.ndarray, temp_degC: np.ndarray) -> np.ndarray:
        return (self.offset_lsb + self.sensitivity * x + self.cubic * x**3
                + self.temp_coeff * (temp_degC - REFERENCE_TEMP_DEGC))

    def saturate(self, code: np.ndarray) -> np.ndarray:
        outside = (code < self.rail_min) | (code > self.rail_max)
        clipped = np.clip(code, self.rail_min, self.rail_max)
        return np.where(outside & self.overflows, self.overflow_code, clipped)


class SensorModel:
    """Stimuli in the unit's axes → (n, 13) int32 codes, with noise and bias random walk.

    Keeps the bias random walk between calls, so call `sample` with increasing times (a
    time before the previous call's last adds no walk). Same seed, same times, same codes.
    """

    def __init__(self, truth: UnitTruth, sample_rate_hz: float, seed: int):
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz {sample_rate_hz!r}: expected > 0")
        self.truth = truth
        self.sample_rate_hz = float(sample_rate_hz)
        self._params = _ChannelArrays([truth.channels[name] for name in CHANNEL_NAMES])
        # White noise over the Nyquist band (the ADXL345's bandwidth is ODR/2 by design),
        # plus the ADC's own: the per-sample std of each channel, before rounding.
        sensor_noise_lsb = (self._params.noise_density * np.sqrt(self.sample_rate_hz / 2.0)
                            * np.abs(self._params.sensitivity))
        self.noise_lsb = np.hypot(sensor_noise_lsb, self._params.adc_noise_lsb)
        noise_seed, walk_seed = np.random.SeedSequence(seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seed)
        self._walk_rng = np.random.default_rng(walk_seed)
        self._bias_walk_lsb = np.zeros(len(CHANNEL_NAMES))
        self._last_t_s: float | None = None
        # The walk of every output at each sample of the last `sample` call, (n, 13) lsb: the
        # truth a Monte Carlo grades a run-mean bias against (nothing in the model reads it).
        self.last_walk_lsb = np.zeros((0, len(CHANNEL_NAMES)))

    @property
    def bias_walk_lsb(self) -> np.ndarray:
        """The bias random walk of every output after the last sample, lsb (the truth a
        calibration's end-of-run bias is graded against)."""
        return self._bias_walk_lsb.copy()

    def channel_inputs(self, omega_unit_dps, specific_force_unit_g, field_unit_gauss,
                       temp_degC) -> np.ndarray:
        """(n, 13) input of each output along its own sensing axis, in its unit."""
        omega = _rows3("omega_unit_dps", omega_unit_dps)
        force = _rows3("specific_force_unit_g", specific_force_unit_g)
        field_g = _rows3("field_unit_gauss", field_unit_gauss)
        n = omega.shape[0]
        temp = np.broadcast_to(np.asarray(temp_degC, dtype=float), (n,))
        if force.shape[0] != n or field_g.shape[0] != n:
            raise ValueError(f"stimuli of {n}, {force.shape[0]}, {field_g.shape[0]} rows: "
                             "expected the same number of samples in each")
        t = self.truth
        acc = force @ t.acc_misalignment.T
        rate = omega @ t.gyro_misalignment.T + force @ t.gyro_g_sensitivity_dps_per_g.T
        mag = field_g @ t.mag_misalignment.T
        return np.column_stack((acc, rate, rate, mag, temp))

    def expected_codes(self, omega_unit_dps, specific_force_unit_g, field_unit_gauss,
                       temp_degC) -> np.ndarray:
        """(n, 13) float noiseless mean codes (no noise, walk or rounding), rails applied."""
        x = self.channel_inputs(omega_unit_dps, specific_force_unit_g, field_unit_gauss,
                                temp_degC)
        return self._params.saturate(self._params.transfer(x, x[:, -1:]))

    def sample(self, t_s: np.ndarray, omega_unit_dps: np.ndarray,
               specific_force_unit_g: np.ndarray, field_unit_gauss: np.ndarray,
               temp_degC: np.ndarray) -> np.ndarray:
        """(n, 13) int32 codes in CHANNELS order for n samples at times t_s (seconds)."""
        t_s = np.asarray(t_s, dtype=float).reshape(-1)
        x = self.channel_inputs(omega_unit_dps, specific_force_unit_g, field_unit_gauss,
                                temp_degC)
        if x.shape[0] != t_s.shape[0]:
            raise ValueError(f"{t_s.shape[0]} times for {x.shape[0]} stimuli: expected one each")
        analog = self._params.transfer(x, x[:, -1:])
        analog += self._walk(t_s)
        analog += self._noise_rng.standard_normal(analog.shape) * self.noise_lsb
        return self._params.saturate(np.rint(analog)).astype(np.int32)

    def _walk(self, t_s: np.ndarray) -> np.ndarray:
        previous = t_s[0] if self._last_t_s is None else self._last_t_s
        dt_s = np.clip(np.diff(t_s, prepend=previous), 0.0, None)
        steps = (self._walk_rng.standard_normal((t_s.shape[0], len(CHANNEL_NAMES)))
                 * np.sqrt(dt_s)[:, None] * self._params.bias_walk_lsb_per_rts)
        walk = self._bias_walk_lsb + np.cumsum(steps, axis=0)
        self.last_walk_lsb = walk
        if t_s.shape[0]:
            self._bias_walk_lsb = walk[-1].copy()
            self._last_t_s = float(max(t_s[-1], previous))
        return walk


def _rows3(name: str, values) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} of shape {arr.shape}: expected (n, 3)")
    return arr


def kinematics(mount: Mount, radius_m: float, tilt_deg: float, angle_deg, rate_dps,
               accel_dps2, *, field_gauss: float = EARTH_FIELD_GAUSS,
               inclination_deg: float = EARTH_INCLINATION_DEG, heading_deg: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(omega_unit_dps, specific_force_unit_g, field_unit_gauss), each (n, 3).

    Table frame (app.contracts.orientation): X toward the centre, Z up, Y = Z x X. The unit sits
    at -radius*X from the axis, so for a counter-clockwise (positive) rate it moves along
    -Y: the tangential acceleration r*dw/dt appears on -Y. Specific force = acceleration
    minus gravity: +1 g on Z for a level table, centripetal w^2 r on +X. A table tilted by
    tilt_deg leans gravity by g*sin(tilt) toward a fixed world direction that, at table
    angle 0, is table +X, and rotates by -angle in the table frame. The Earth's field points
    north (table +X at angle 0 for heading_deg = 0) and down by inclination_deg; its
    horizontal part rotates with the table angle (the small tilt is ignored for the field).
    """
    angle_rad = np.deg2rad(np.atleast_1d(np.asarray(angle_deg, dtype=float)))
    rate_dps = np.atleast_1d(np.asarray(rate_dps, dtype=float))
    accel_dps2 = np.atleast_1d(np.asarray(accel_dps2, dtype=float))
    if not (angle_rad.shape == rate_dps.shape == accel_dps2.shape) or angle_rad.ndim != 1:
        raise ValueError(f"angle, rate and accel of shapes {angle_rad.shape}, {rate_dps.shape}, "
                         f"{accel_dps2.shape}: expected three (n,) arrays")
    if radius_m < 0:
        raise ValueError(f"radius_m {radius_m!r}: expected >= 0")
    zeros = np.zeros_like(rate_dps)
    omega_table = np.column_stack((zeros, zeros, rate_dps))

    w_rad_s = np.deg2rad(rate_dps)
    tilt = np.deg2rad(tilt_deg)
    force_table = np.column_stack((
        w_rad_s**2 * radius_m / STANDARD_GRAVITY_M_S2 + np.sin(tilt) * np.cos(angle_rad),
        -radius_m * np.deg2rad(accel_dps2) / STANDARD_GRAVITY_M_S2
        - np.sin(tilt) * np.sin(angle_rad),
        np.full_like(rate_dps, np.cos(tilt))))

    horizontal_gauss = field_gauss * np.cos(np.deg2rad(inclination_deg))
    north_rad = np.deg2rad(heading_deg) - angle_rad
    field_table = np.column_stack((
        horizontal_gauss * np.cos(north_rad), horizontal_gauss * np.sin(north_rad),
        np.full_like(rate_dps, -field_gauss * np.sin(np.deg2rad(inclination_deg)))))

    to_unit = mount.table_to_unit().T  # row vectors: v_unit = v_table @ R.T
    return omega_table @ to_unit, force_table @ to_unit, field_table @ to_unit
