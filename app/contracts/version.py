"""The software version every record carries (run.json, the agent's hello, calibrations)."""
from __future__ import annotations

import importlib.metadata


def software_version() -> str:
    """The installed wimucal distribution's version, or "unknown" from a bare source tree."""
    try:
        return importlib.metadata.version("wimucal")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"
