"""`python -m bench [NAME [ARGS...]]`: run every bench/bench_*.py module's main(), or one.

`python -m bench decode --flag` runs bench_decode.main() with sys.argv = [its file, --flag].
Running all of them goes on past a failing one and exits non-zero if any failed.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent


def discover() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))


def run_one(name: str, args: list[str]) -> int:
    module = importlib.import_module(f"bench.bench_{name}")
    sys.argv = [module.__file__ or name, *args]
    print(f"== bench {name}", flush=True)
    return int(module.main() or 0)


def main(argv: list[str]) -> int:
    names = discover()
    if argv:
        if argv[0] not in names:
            print(f"python -m bench: no benchmark {argv[0]!r}; expected one of "
                  f"{', '.join(names)}", file=sys.stderr)
            return 2
        return run_one(argv[0], argv[1:])
    failed = []
    for name in names:
        try:
            code = run_one(name, [])
        except Exception as exc:  # noqa: BLE001 - one broken bench must not hide the others
            print(f"bench {name} failed: {exc!r}", file=sys.stderr)
            code = 1
        if code:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
