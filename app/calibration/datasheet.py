"""Datasheet conversion values (docs/hardware.md), the baseline a calibration beats.

The gyro figures are the paper's Table II "Datasheet" row: 1.35 V zero-rate output and
2.27 mV/(deg/s) read by a 12-bit ADC on a 2.5 V reference.
"""
from __future__ import annotations

ADC_CODES = 4096
ADC_REFERENCE_V = 2.5

# family (channel name without its axis) -> (zero_offset_lsb, sensitivity per input unit)
DATASHEET: dict[str, tuple[float, float]] = {
    "gyro_440": (1.35 / ADC_REFERENCE_V * ADC_CODES, 2.27e-3 * ADC_CODES / ADC_REFERENCE_V),
    # The plain output's 0.5 mV/(deg/s) is inferred, not published.
    "gyro_2000": (1.35 / ADC_REFERENCE_V * ADC_CODES, 0.5e-3 * ADC_CODES / ADC_REFERENCE_V),
    "acc": (0.0, 256.0),  # ADXL345, +-2 g, 10-bit: signed codes, 256 lsb/g typical
}


def channel_axis_family(name: str) -> tuple[str | None, str]:
    """'gyro_z_440' -> ('z', 'gyro_440'); 'acc_x' -> ('x', 'acc'); 'temp' -> (None, 'temp')."""
    parts = name.split("_")
    axes = [p for p in parts if p in ("x", "y", "z")]
    if len(axes) != 1:
        return None, name
    return axes[0], "_".join(p for p in parts if p != axes[0])


def datasheet_conversion(channel: str) -> tuple[float, float] | None:
    """(zero_offset_lsb, sensitivity) for a channel, or None when no datasheet figure exists."""
    return DATASHEET.get(channel_axis_family(channel)[1])

# HMC5843 (docs/hardware.md): 12-bit signed output, -4096 on overflow.
MAG_OVERFLOW_CODE = -4096
MAG_RAILS = (-2048, 2047)
# The temperature channel's analog sensor: 500 mV at 0 degC, 10 mV/degC, 12-bit ADC on 2.5 V
# (docs/hardware.md). Not calibrated on a turntable: the unit model carries these figures.
TEMP_ZERO_DEGC_LSB = 0.5 / ADC_REFERENCE_V * ADC_CODES
TEMP_LSB_PER_DEGC = 0.010 / ADC_REFERENCE_V * ADC_CODES

# Output rails by family (docs/hardware.md): a code there is a saturated reading.
CODE_RAILS: dict[str, tuple[int, int]] = {"acc": (-512, 511), "gyro_440": (0, ADC_CODES - 1),
                                          "gyro_2000": (0, ADC_CODES - 1), "mag": MAG_RAILS,
                                          "temp": (0, ADC_CODES - 1)}
