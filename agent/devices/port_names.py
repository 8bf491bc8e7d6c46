"""Serial port names that survive a replug, and advice when a name will not.

The kernel hands out /dev/ttyUSB<n> and /dev/ttyACM<n> in plug order: after a replug or a
reboot the base station can come back as /dev/ttyUSB1 and the turntable as /dev/ttyUSB0.
udev's /dev/serial/by-id/ links (the adapter's vendor, model and serial number) and a lab's
own udev SYMLINK rules (deploy/udev/) keep one name per device; docs/deploy.md says how.
"""
from __future__ import annotations

import re
from pathlib import Path

BY_ID_DIR = Path("/dev/serial/by-id")
# The kernel's enumeration-order names for USB serial adapters (FTDI, CP210x, CDC ACM).
_ENUMERATED = re.compile(r"^/dev/tty(USB|ACM)\d+$")


def is_enumerated_name(url: str) -> bool:
    """True for /dev/ttyUSB<n> / ttyACM<n>: names that may change after a replug."""
    return bool(_ENUMERATED.match(url))


def stable_names(url: str, by_id_dir: Path = BY_ID_DIR) -> list[Path]:
    """The by-id links that point at device `url` now (none if it or the folder is absent)."""
    try:
        target = Path(url).resolve(strict=True)
        links = sorted(by_id_dir.iterdir())
    except OSError:
        return []
    return [link for link in links if link.resolve() == target]


def replug_advice(url: str, by_id_dir: Path = BY_ID_DIR) -> str:
    """A sentence for a log or an error when `url` is an enumeration-order name, else ""."""
    if not is_enumerated_name(url):
        return ""
    names = stable_names(url, by_id_dir)
    now = f" (it is {names[0]} now)" if names else ""
    return (f"{url} is a name the kernel gives in plug order and may change after a replug "
            f"or reboot: give the port's {by_id_dir}/ name instead{now}, see docs/deploy.md")
