"""Physical constants every part agrees on."""
from __future__ import annotations

# Standard acceleration of gravity (3rd CGPM, 1901): the g of every accelerometer figure.
STANDARD_GRAVITY_M_S2 = 9.80665
