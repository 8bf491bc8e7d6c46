"""Program memory: the blocks entered between `PGM` and `PGM`, their labels, and LIST.

A block is what one PGM session entered; it is named by its first label, and entering a block
of the same name again replaces it (the lab re-uploads a program to the same address). Labels
are global: a program CALLs the library block's subroutines by their labels. Every line is
checked as it is entered: a keyword the program mode does not take is refused (4013), a
variable never declared with VAR (nor a controller variable) is refused (5001), a label that
another block already has is refused (8004). Branch targets are checked when a program is
started (8003): a block may branch to one entered after it.
"""
from __future__ import annotations

from collections.abc import Callable

from agent.sim.mxlang.errors import (
    ERROR_ILLEGAL_VARIABLE,
    ERROR_LABEL_EXISTS,
    ERROR_PROGRAM_NOT_FOUND,
    ERROR_UNACCEPTABLE_COMMAND,
    ERROR_UNDEFINED_LABEL,
    MxError,
)
from agent.sim.mxlang.parse import Statement

# What a program may contain; the rest (EXEC, PGM, LIST, SAVE, VAR, a bare label) is typed.
PROGRAM_KEYWORDS = frozenset({
    "LBL", "END", "RET", "SET", "INC", "DEC", "PRINT", "BR", "CALL", "DELAY", "HOLD", "SLEW",
    "SSTP", "MOVA", "MOVR"})


class ProgramMemory:
    def __init__(self) -> None:
        self.blocks: dict[str, list[Statement]] = {}
        self.labels: dict[str, tuple[str, int]] = {}   # LABEL -> (block, statement index)

    def entry(self, known_variable: Callable[[str], bool]) -> ProgramEntry:
        return ProgramEntry(self, known_variable)

    def has(self, label: str) -> bool:
        return label.upper() in self.labels

    def where(self, label: str) -> tuple[str, int]:
        try:
            return self.labels[label.upper()]
        except KeyError:
            raise MxError(ERROR_UNDEFINED_LABEL, f"no label {label}") from None

    def listing(self, name: str | None) -> list[str]:
        """LIST: the named block's lines (or every block's) as entered, without comments."""
        if name is None:
            return [s.text for block in sorted(self.blocks) for s in self.blocks[block]]
        if name.upper() not in self.blocks:
            raise MxError(ERROR_PROGRAM_NOT_FOUND, f"no program {name}")
        return [s.text for s in self.blocks[name.upper()]]

    def check_links(self) -> None:
        """Every BR and CALL in memory names a label that exists (8003 if not)."""
        for block in self.blocks.values():
            for statement in block:
                if statement.keyword in ("BR", "CALL") and statement.name not in self.labels:
                    raise MxError(ERROR_UNDEFINED_LABEL,
                                  f"{statement.text!r} branches to a missing label")

    def _drop(self, block: str) -> None:
        for statement in self.blocks.pop(block, []):
            if statement.keyword == "LBL" and statement.name is not None:
                self.labels.pop(statement.name, None)


class ProgramEntry:
    """One PGM session: `add` checks and stores each line of the block as it comes."""

    def __init__(self, memory: ProgramMemory, known_variable: Callable[[str], bool]) -> None:
        self._memory = memory
        self._known_variable = known_variable
        self._block: str | None = None

    def add(self, statement: Statement) -> None:
        if statement.keyword not in PROGRAM_KEYWORDS:
            raise MxError(ERROR_UNACCEPTABLE_COMMAND, f"{statement.keyword} is not a program line")
        if self._block is None and statement.keyword != "LBL":
            raise MxError(ERROR_UNACCEPTABLE_COMMAND, "a program block starts with LBL name")
        unknown = sorted(n for n in statement.variables() if not self._known_variable(n))
        if unknown:
            raise MxError(ERROR_ILLEGAL_VARIABLE, f"undeclared {', '.join(unknown)}")
        memory = self._memory
        if self._block is None:
            assert statement.name is not None  # an LBL statement always names its label
            memory._drop(statement.name)
            if statement.name in memory.labels:
                raise MxError(ERROR_LABEL_EXISTS, f"label {statement.name} exists")
            self._block = statement.name
            memory.blocks[self._block] = []
        elif statement.keyword == "LBL" and statement.name in memory.labels:
            raise MxError(ERROR_LABEL_EXISTS, f"label {statement.name} exists")
        block = memory.blocks[self._block]
        if statement.keyword == "LBL" and statement.name is not None:
            memory.labels[statement.name] = (self._block, len(block))
        block.append(statement)
