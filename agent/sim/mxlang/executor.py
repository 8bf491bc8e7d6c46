"""Runs a stored program against a machine (the simulated controller), in simulated time.

The executor keeps its own program time: statements take no time, `DELAY ms` moves it on by
exactly ms, and `HOLD 2` to the end of the last motion command. `run_until(now_s)` executes
every statement due by now_s and returns when the program next needs to run, so a thread
that wakes late catches up with the program's timing intact (a controller's timer does not
run late because the host is busy). Reads happen at the program's time; so do motion
commands, no earlier than the machine allows (what the WIMU sampled stays true).

A fault while running (a division by zero, a motion refused) stops the program with its
error code set, as the controller does; `error_code` says which.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from agent.sim.mxlang.errors import (
    ERROR_CALL_STACK,
    ERROR_ILLEGAL_VARIABLE,
    ERROR_VALUE_OUT_OF_RANGE,
    MxError,
)
from agent.sim.mxlang.memory import ProgramMemory
from agent.sim.mxlang.parse import Cond, Expr, Statement

# (sim) how deep CALLs nest; the manual's limit is unknown to us.
MAX_CALL_DEPTH = 16
# Statements run per call of run_until before the thread gets the port back: a loop without
# a DELAY spins, as on the controller, but never locks out ESC.
_STATEMENTS_PER_SLICE = 20000

Value = float | bool  # flags (MVG, ERR) are booleans: TRUE/FALSE in PRINT, 1/0 in arithmetic


class Machine(Protocol):
    def read(self, name: str, t_s: float) -> Value | str: ...
    def assign(self, name: str, value: float, t_s: float) -> None: ...
    def motion_command(self, keyword: str, value: float, flag: int, t_s: float) -> None: ...
    def motion_done_s(self) -> float: ...
    def print_line(self, text: str) -> None: ...


def format_value(value: Value | str) -> str:
    """The controller's PRINT of a value: flags TRUE/FALSE, numbers to 6 decimals without
    trailing zeros (**choice**: the MicroLYNX's own number format is unknown to us)."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "TRUE" if value else "FALSE"
    text = f"{round(value, 6) + 0.0:.6f}".rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def evaluate(expr: Expr, read: Callable[[str], Value | str]) -> float:
    kind = expr[0]
    if kind == "num":
        return float(expr[1])
    if kind == "var":
        value = read(expr[1])
        if isinstance(value, str):
            raise MxError(ERROR_ILLEGAL_VARIABLE, f"{expr[1]} is text, not a number")
        return float(value)
    if kind == "neg":
        return -evaluate(expr[1], read)
    op, left, right = expr[1], evaluate(expr[2], read), evaluate(expr[3], read)
    if op == "+":
        result = left + right
    elif op == "-":
        result = left - right
    elif op == "*":
        result = left * right
    else:
        if right == 0:
            raise MxError(ERROR_VALUE_OUT_OF_RANGE, "division by zero")
        result = left / right
    if not math.isfinite(result):
        raise MxError(ERROR_VALUE_OUT_OF_RANGE, "arithmetic overflow")
    return result


def holds(cond: Cond, read: Callable[[str], Value | str]) -> bool:
    op, left, right = cond[0], evaluate(cond[1], read), evaluate(cond[2], read)
    return {"=": left == right, "<>": left != right, "<": left < right, ">": left > right,
            "<=": left <= right, ">=": left >= right}[op]


def render(items: tuple, read: Callable[[str], Value | str]) -> str:
    """PRINT's items side by side: text as it is, a lone variable in its own format (a flag
    prints TRUE/FALSE), any other expression as a number."""
    parts = []
    for kind, item in items:
        if kind == "str":
            parts.append(item)
        elif item[0] == "var":
            parts.append(format_value(read(item[1])))
        else:
            parts.append(format_value(evaluate(item, read)))
    return "".join(parts)


class Executor:
    def __init__(self, memory: ProgramMemory, machine: Machine, label: str, t_s: float) -> None:
        memory.check_links()
        self._memory = memory
        self._machine = machine
        self._block, self._index = memory.where(label)
        self._stack: list[tuple[str, int]] = []
        self._pending_text = ""
        self.t_s = t_s
        self.finished = False
        self.error_code: int | None = None

    def stop(self) -> None:
        """ESC, SSTP 1, a stall: the program ends where it is; it prints nothing more."""
        self.finished = True

    def run_until(self, now_s: float) -> float:
        """Execute what is due by now_s; return the simulated time it next runs (inf: done)."""
        for _ in range(_STATEMENTS_PER_SLICE):
            if self.finished:
                return math.inf
            if self.t_s > now_s:
                return self.t_s
            block = self._memory.blocks.get(self._block, [])
            if self._index >= len(block):
                self.finished = True  # ran off the end of a block: as END
                return math.inf
            statement = block[self._index]
            self._index += 1
            try:
                self._execute(statement)
            except MxError as exc:
                self.error_code = exc.code
                self.finished = True
        return now_s

    def _read(self, name: str) -> Value | str:
        return self._machine.read(name, self.t_s)

    def _execute(self, s: Statement) -> None:
        keyword, machine = s.keyword, self._machine
        if keyword in ("LBL",):
            return
        if keyword == "END":
            self.finished = True
        elif keyword == "SET":
            assert s.name is not None and s.expr is not None
            machine.assign(s.name, evaluate(s.expr, self._read), self.t_s)
        elif keyword in ("INC", "DEC"):
            assert s.name is not None
            step = 1.0 if keyword == "INC" else -1.0
            machine.assign(s.name, evaluate(("var", s.name), self._read) + step, self.t_s)
        elif keyword == "PRINT":
            self._pending_text += render(s.items, self._read)
            if s.newline:
                machine.print_line(self._pending_text)
                self._pending_text = ""
        elif keyword in ("BR", "CALL"):
            if s.cond is not None and not holds(s.cond, self._read):
                return
            assert s.name is not None
            if keyword == "CALL":
                if len(self._stack) >= MAX_CALL_DEPTH:
                    raise MxError(ERROR_CALL_STACK, "CALLs nested too deep")
                self._stack.append((self._block, self._index))
            self._block, self._index = self._memory.where(s.name)
        elif keyword == "RET":
            if not self._stack:
                raise MxError(ERROR_CALL_STACK, "RET without CALL")
            self._block, self._index = self._stack.pop()
        elif keyword == "DELAY":
            assert s.expr is not None
            delay_ms = evaluate(s.expr, self._read)
            if delay_ms < 0:
                raise MxError(ERROR_VALUE_OUT_OF_RANGE, "DELAY < 0")
            self.t_s += delay_ms / 1000.0
        elif keyword == "HOLD":
            if s.flag == 2:
                self.t_s = max(self.t_s, machine.motion_done_s())
        else:  # SLEW, SSTP, MOVA, MOVR
            value = 0.0 if s.expr is None else evaluate(s.expr, self._read)
            machine.motion_command(keyword, value, s.flag, self.t_s)
