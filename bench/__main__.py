"""``python -m bench AREA [AREA ...]``: run each area's benchmark (``bench/<area>.py``) in turn.

Each runs in its own process so that one area's thread settings or imports do not colour another's.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

#: ``fuzz`` is a target of its own (``make fuzz``): hours for the full run, not a benchmark.
AREAS = sorted(p.stem for p in Path(__file__).parent.glob("*.py") if p.stem not in {"__init__", "__main__", "common", "fuzz"})
#: What ``python -m bench`` runs without arguments: the soak (an hour or more) runs as ``make soak``.
DEFAULT_AREAS = [a for a in AREAS if a != "soak"]


def main(argv: list[str]) -> int:
    areas = argv or DEFAULT_AREAS
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        print(f"unknown bench area(s) {', '.join(unknown)}; known: {', '.join(AREAS)}", file=sys.stderr)
        return 2
    failed = [a for a in areas if subprocess.call([sys.executable, "-m", f"bench.{a}"]) != 0]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
