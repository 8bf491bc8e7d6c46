"""The controller's error codes, grouped by thousands as on the MicroLYNX.

Codes marked (sim) are our choice where the manual's number was not found; the driver's
ERROR_MEANINGS (agent/devices/microlynx.py) names them all.
"""
from __future__ import annotations

ERROR_UNACCEPTABLE_COMMAND = 4013  # unknown keyword, malformed argument or expression
ERROR_ILLEGAL_VARIABLE = 5001      # unknown (never declared with VAR) or read-only
ERROR_ESTOP_ACTIVE = 6003          # (sim) motion refused while the e-stop input is pressed
ERROR_STALL = 7001
ERROR_PROGRAM_NOT_FOUND = 8001     # (sim) EXEC or LIST of a label that is not in memory
ERROR_PROGRAM_RUNNING = 8002       # (sim) EXEC, PGM or a motion command while a program runs
ERROR_UNDEFINED_LABEL = 8003       # (sim) EXEC of a program that branches to a missing label
ERROR_LABEL_EXISTS = 8004          # (sim) LBL of a name another program block already has
ERROR_CALL_STACK = 8005            # (sim) RET without CALL, or CALLs nested too deep
ERROR_VALUE_OUT_OF_RANGE = 9001    # (sim) e.g. ACCL = 0, ECHO = 3, a division by zero


class MxError(Exception):
    """The controller refuses a line or stops a program: `code` is what PRINT ERROR reads."""

    def __init__(self, code: int, why: str = "") -> None:
        super().__init__(f"error {code}" + (f": {why}" if why else ""))
        self.code = code
