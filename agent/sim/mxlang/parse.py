"""One line of the dialect -> a Statement, or MxError with the controller's code.

Grammar (docs/simulator.md; `'` starts a comment outside a string, keywords and names are
case-insensitive):

    LBL name | END | RET | PGM [addr] | LIST [name] | SAVE | EXEC name
    VAR name = expr | name = expr | INC name | DEC name
    PRINT item[,item...][;]          item: "text" or expr; `;` keeps the line open
    BR label[, cond] | CALL label[, cond]      cond: expr (= <> < > <= >=) expr
    DELAY expr (ms) | HOLD 0|2 | SLEW expr[,0|1] | SSTP [0|1] | MOVA expr | MOVR expr

An expression is numbers, variables, + - * / and parentheses, with the usual precedence.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from agent.programs import strip_comment
from agent.sim.mxlang.errors import ERROR_UNACCEPTABLE_COMMAND, MxError

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,7}")  # labels and user variables: 1-8 characters
_TOKEN = re.compile(
    r'\s*(?:(?P<num>\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+)|(?P<name>[A-Za-z][A-Za-z0-9_]*)'
    r'|(?P<str>"[^"]*")|(?P<op><>|<=|>=|[-+*/()=<>,;]))')
COMPARISONS = ("=", "<>", "<", ">", "<=", ">=")

# An expression: ("num", value) | ("var", NAME) | ("neg", e) | ("bin", op, a, b).
Expr = tuple
Cond = tuple  # (op, left Expr, right Expr)


@dataclass(frozen=True)
class Statement:
    keyword: str                     # LBL, END, RET, VAR, SET, INC, PRINT, BR, SLEW, ...
    text: str                        # the line as LIST prints it (comment and indent removed)
    name: str | None = None          # label or variable
    expr: Expr | None = None
    cond: Cond | None = None
    items: tuple = ()                # PRINT: ("str", text) or ("expr", Expr)
    newline: bool = True             # PRINT without a trailing `;`
    flag: int = 0                    # SLEW r,1 / SSTP 1 / HOLD n

    def variables(self) -> set[str]:
        """Every variable the statement reads or writes (checked when it is entered)."""
        names: set[str] = set()
        exprs = [self.expr, *(self.cond[1:] if self.cond else ()),
                 *(e for kind, e in self.items if kind == "expr")]
        for expr in exprs:
            _collect(expr, names)
        if self.keyword in ("SET", "VAR", "INC", "DEC") and self.name:
            names.add(self.name)
        return names


def _collect(expr: Expr | None, names: set[str]) -> None:
    if expr is None:
        return
    if expr[0] == "var":
        names.add(expr[1])
    for part in expr[1:]:
        if isinstance(part, tuple):
            _collect(part, names)


def _refuse(why: str) -> MxError:
    return MxError(ERROR_UNACCEPTABLE_COMMAND, why)


class _Tokens:
    def __init__(self, text: str) -> None:
        self.items: list[tuple[str, str]] = []
        position = 0
        while position < len(text):
            match = _TOKEN.match(text, position)
            if match is None or match.end() == position:
                if text[position:].strip():
                    raise _refuse(f"unexpected {text[position:]!r}")
                break
            kind = match.lastgroup or ""
            self.items.append((kind, match.group(kind)))
            position = match.end()
        self.index = 0

    def peek(self) -> tuple[str, str] | None:
        return self.items[self.index] if self.index < len(self.items) else None

    def take(self, value: str | None = None) -> tuple[str, str]:
        token = self.peek()
        if token is None or (value is not None and token[1] != value):
            raise _refuse(f"expected {value or 'more'}")
        self.index += 1
        return token

    def done(self) -> bool:
        return self.index >= len(self.items)

    def end(self) -> None:
        if not self.done():
            raise _refuse(f"unexpected {self.peek()!r}")

    def expression(self) -> Expr:
        left = self._term()
        while (token := self.peek()) is not None and token[1] in ("+", "-"):
            self.index += 1
            left = ("bin", token[1], left, self._term())
        return left

    def _term(self) -> Expr:
        left = self._factor()
        while (token := self.peek()) is not None and token[1] in ("*", "/"):
            self.index += 1
            left = ("bin", token[1], left, self._factor())
        return left

    def _factor(self) -> Expr:
        kind, value = self.take()
        if value == "-":
            return ("neg", self._factor())
        if value == "(":
            inner = self.expression()
            self.take(")")
            return inner
        if kind == "num":
            number = float(value)
            if not math.isfinite(number):
                raise _refuse(f"not a finite number: {value}")
            return ("num", number)
        if kind == "name":
            return ("var", value.upper())
        raise _refuse(f"expected a number or a variable, got {value!r}")

    def condition(self) -> Cond:
        left = self.expression()
        kind, op = self.take()
        if op not in COMPARISONS:
            raise _refuse(f"expected one of {' '.join(COMPARISONS)}, got {op!r}")
        return (op, left, self.expression())

    def name(self) -> str:
        kind, value = self.take()
        if kind != "name" or not NAME.fullmatch(value):
            raise _refuse(f"expected a name of 1-8 letters/digits, got {value!r}")
        return value.upper()


def _flag(tokens: _Tokens, allowed: tuple[int, ...]) -> int:
    if tokens.done():
        return 0
    kind, value = tokens.take()
    if kind != "num" or float(value) not in allowed:
        raise _refuse(f"expected one of {allowed}, got {value!r}")
    return int(float(value))


def parse_line(line: str) -> Statement | None:
    """The statement on one line, None for a blank or comment line; MxError if refused."""
    text = strip_comment(line)
    if not text:
        return None
    tokens = _Tokens(text)
    kind, word = tokens.take()
    keyword = word.upper()
    if kind != "name":
        raise _refuse(f"a line starts with a keyword or a variable, got {word!r}")
    if keyword in ("END", "RET", "SAVE"):
        tokens.end()
        return Statement(keyword, text)
    if keyword in ("LBL", "EXEC"):
        name = tokens.name()
        tokens.end()
        return Statement(keyword, text, name=name)
    if keyword in ("PGM", "LIST"):
        argument = None if tokens.done() else tokens.take()[1].upper()
        tokens.end()
        return Statement(keyword, text, name=argument)
    if keyword in ("BR", "CALL"):
        name = tokens.name()
        cond = None
        if not tokens.done():
            tokens.take(",")
            cond = tokens.condition()
        tokens.end()
        return Statement(keyword, text, name=name, cond=cond)
    if keyword in ("INC", "DEC"):
        name = tokens.name()
        tokens.end()
        return Statement(keyword, text, name=name)
    if keyword == "PRINT":
        return _print(tokens, text)
    if keyword in ("DELAY", "MOVA", "MOVR"):
        expr = tokens.expression()
        tokens.end()
        return Statement(keyword, text, expr=expr)
    if keyword == "SLEW":
        expr = tokens.expression()
        flag = 0
        if not tokens.done():
            tokens.take(",")
            flag = _flag(tokens, (0, 1))
        tokens.end()
        return Statement(keyword, text, expr=expr, flag=flag)
    if keyword in ("SSTP", "HOLD"):
        flag = _flag(tokens, (0, 1) if keyword == "SSTP" else (0, 2))
        tokens.end()
        return Statement(keyword, text, flag=flag)
    if keyword == "VAR":
        name = tokens.name()
        tokens.take("=")
        expr = tokens.expression()
        tokens.end()
        return Statement("VAR", text, name=name, expr=expr)
    if tokens.peek() is not None and tokens.peek() == ("op", "="):
        tokens.take("=")
        expr = tokens.expression()
        tokens.end()
        return Statement("SET", text, name=keyword, expr=expr)
    if tokens.done():
        return Statement("RUN", text, name=keyword)  # a label typed alone runs its program
    raise _refuse(f"unknown keyword {word!r}")


def _print(tokens: _Tokens, text: str) -> Statement:
    items: list[tuple[str, object]] = []
    newline = True
    while not tokens.done():
        token = tokens.peek()
        assert token is not None
        if token[1] == ";" and tokens.index == len(tokens.items) - 1:
            tokens.take()
            newline = False
            break
        if token[0] == "str":
            tokens.take()
            items.append(("str", token[1][1:-1]))
        else:
            items.append(("expr", tokens.expression()))
        if not tokens.done() and tokens.peek() != ("op", ";"):
            tokens.take(",")
    if not items:
        raise _refuse("PRINT needs at least one item")
    return Statement("PRINT", text, items=tuple(items), newline=newline)
