"""python -m experiments [--quick] [--seed S] [--out DIR] [--only NAME ...] [--object NAME_OR_MESH ...]"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from experiments.report import EvalSettings, write_report

#: The experiments in report order: module name in experiments/ -> what it re-runs.
EXPERIMENTS = {
    "score_vs_physics": "Fig. 8.2: random top-down grasps binned by score vs held and movement; scorers side by side; calibration",
    "hitl": "sec. 8.3: detector-only vs HitL (refined) grasps on identical resets, failure causes",
}

DEFAULT_OUT = Path(__file__).parent / "results"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments", description=__doc__)
    p.add_argument("--quick", action="store_true", help="a small run: fewer objects and trials")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--only", nargs="+", choices=sorted(EXPERIMENTS), default=None)
    p.add_argument("--object", action="append", default=[], help="an extra object: library name or mesh file")
    p.add_argument("--workers", type=int, default=0, help="trial processes (default: up to 2)")
    args = p.parse_args(argv)
    settings = EvalSettings(seed=args.seed, quick=args.quick, objects=tuple(args.object), workers=args.workers)
    sections = []
    t0 = time.time()
    for name in args.only or EXPERIMENTS:
        module = importlib.import_module(f"experiments.{name}")
        sections.append(module.run(settings, args.out))
    header = (f"# Evaluation report\n\n`python -m experiments{' --quick' if args.quick else ''} --seed {args.seed}`, "
              f"{time.time() - t0:.0f} s.")
    print(write_report(sections, args.out, header))
    return 0


if __name__ == "__main__":
    sys.exit(main())
