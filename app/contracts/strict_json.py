"""JSON that every database column can hold: no NaN or Infinity (PostgreSQL's JSON refuses
them), integers within 64 bits, nesting bounded. The wire protocol parses every frame with it.
"""
from __future__ import annotations

import json
import math
from typing import Any

# Integers beyond 64 bits fit no database column a message ends up in (packet counts, ids).
INT64_MIN, INT64_MAX = -2**63, 2**63 - 1


class _Refused(Exception):
    """Raised from inside json.loads by the hooks below; becomes a ValueError."""


def _refuse_constant(name: str) -> None:
    # PostgreSQL's JSON columns refuse NaN and Infinity: a message holding one could never be
    # stored, and the agent would resend it forever.
    raise _Refused(f"{name} is not a number JSON allows; every number must be finite")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e400 overflows to infinity
        raise _Refused(f"{text[:40]} overflows a 64-bit float; every number must be finite")
    return value


def _bounded_int(digits: str) -> int:
    # Checked on the text, before int(): a 5000-digit integer costs nothing to refuse.
    value = int(digits) if len(digits) <= 20 else None
    if value is None or not INT64_MIN <= value <= INT64_MAX:
        raise _Refused(f"an integer of {len(digits.lstrip('-'))} digits is beyond 64 bits")
    return value


def _check_depth(data: Any, max_depth: int) -> None:
    pending = [(data, 1)]
    while pending:
        value, depth = pending.pop()
        if depth > max_depth:
            raise _Refused(f"nested deeper than {max_depth} levels")
        children = value.values() if isinstance(value, dict) else \
            value if isinstance(value, list) else ()
        pending.extend((child, depth + 1) for child in children
                       if isinstance(child, (dict, list)))


def loads(frame: str, max_depth: int) -> Any:
    """`frame` parsed as JSON; a ValueError says what is not allowed."""
    try:
        data = json.loads(frame, parse_constant=_refuse_constant, parse_float=_finite_float,
                          parse_int=_bounded_int)
        _check_depth(data, max_depth)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not valid JSON ({exc.msg} at position {exc.pos})") from None
    except RecursionError:
        raise ValueError(f"nested deeper than {max_depth} levels") from None
    except _Refused as exc:
        raise ValueError(str(exc)) from None
    return data
