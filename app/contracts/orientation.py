"""How the unit is mounted on the table: `orientation` = "<up>[,<inward>]".

Each part is a signed unit axis (+x, -x, +y, -y, +z, -z).
- up: the unit axis along the table's rotation axis, pointing up. A positive table rate is
  counter-clockwise seen from above, so a gyro on the `up` axis reads +rate for "+" and -rate
  for "-".
- inward: the unit axis pointing toward the centre of rotation, for a unit at a radius.
  Default: the first of x, y, z that is not the up axis, with "+".

The stimulus acts on the `aligned_axis`: the up axis for a rate test at the centre, the inward
axis for a centripetal test at a radius. `centripetal_sign` is +1 when that axis's positive
direction points toward the centre, -1 when it points away.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AXES = ("x", "y", "z")


class OrientationError(ValueError):
    pass


def _parse_axis(text: str) -> tuple[int, str]:
    text = text.strip().lower()
    if len(text) != 2 or text[0] not in "+-" or text[1] not in AXES:
        raise OrientationError(
            f"orientation axis {text!r}: expected a sign and an axis, one of "
            "+x -x +y -y +z -z")
    return (1 if text[0] == "+" else -1), text[1]


@dataclass(frozen=True)
class Mount:
    up_sign: int
    up_axis: str
    inward_sign: int
    inward_axis: str

    @classmethod
    def parse(cls, orientation: str) -> Mount:
        parts = orientation.split(",")
        if len(parts) not in (1, 2):
            raise OrientationError(
                f"orientation {orientation!r}: expected '<up>' or '<up>,<inward>', e.g. '+z,+x'")
        up_sign, up_axis = _parse_axis(parts[0])
        if len(parts) == 2:
            inward_sign, inward_axis = _parse_axis(parts[1])
            if inward_axis == up_axis:
                raise OrientationError(
                    f"orientation {orientation!r}: up and inward must be different axes")
        else:
            inward_sign, inward_axis = 1, next(a for a in AXES if a != up_axis)
        return cls(up_sign, up_axis, inward_sign, inward_axis)

    def __str__(self) -> str:
        sign = {1: "+", -1: "-"}
        return f"{sign[self.up_sign]}{self.up_axis},{sign[self.inward_sign]}{self.inward_axis}"

    def table_to_unit(self) -> np.ndarray:
        """Rotation matrix R with v_unit = R @ v_table.

        Table frame: X toward the centre (inward, as seen from the unit), Z up, Y = Z x X.
        """
        r = np.zeros((3, 3))
        r[AXES.index(self.inward_axis), 0] = self.inward_sign
        r[AXES.index(self.up_axis), 2] = self.up_sign
        # Third unit axis completes a right-handed frame: column Y = Z x X in unit coordinates.
        r[:, 1] = np.cross(r[:, 2], r[:, 0])
        return r

    def aligned(self, stimulus: str) -> tuple[str, int]:
        """(axis, sign) the stimulus acts on: up for 'rate', inward for 'centripetal'."""
        if stimulus == "rate":
            return self.up_axis, self.up_sign
        if stimulus == "centripetal":
            return self.inward_axis, self.inward_sign
        raise OrientationError(f"stimulus {stimulus!r}: expected 'rate' or 'centripetal'")
