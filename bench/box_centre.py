"""A cube box alone at the table centre, picked through every service: ``python -m bench.box_centre``.

Issue 13, defect 8: this scene held 1 of 10 times. The box lies right under both top-down view
poses, so the fused cloud is its top face only; the refinement took that slab for the object and
turned the closing direction vertical across it (the lower finger went through the unseen side).
Each pick (seeds 0 .. N-1, ``placement="center"``) starts every service afresh by default, as the
issue's picks did (``--warm``: one start for all); the user's click is the centre of the box in
view 0 (ground truth). Reported: picks held, and per pick the path, the outcome and how far the
refined grasp's closing direction leans out of the table plane (a failed pick with 60-75 deg was
this defect).
"""
from __future__ import annotations

import argparse
import numpy as np

from bench.common import row, write_results
from bench.workflow import pick, running_services

OBJECT = "box_cube"


def closing_lean_deg(reply) -> float | None:
    """Angle of the refined grasp's closing direction x_G out of the horizontal plane of B."""
    if reply.refined is None:
        return None
    x_G = reply.refined.pose.matrix()[:3, 0]
    return float(np.degrees(np.arcsin(min(1.0, abs(x_G[2])))))


def one_pick(session, seed: int) -> dict:
    reply, seconds = pick(session, [OBJECT], seed, placement="center")
    lean = closing_lean_deg(reply)
    print(f"seed {seed}: {'held' if reply.success else 'MISS'} on path {reply.path} ({reply.message}); "
          f"closing direction {'-' if lean is None else f'{lean:.0f} deg'} out of the table plane", flush=True)
    return {"seed": seed, "path": reply.path, "held": reply.success, "message": reply.message,
            "closing_lean_deg": lean, "seconds": round(seconds, 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=10, help="picks, seeds 0 .. N-1")
    parser.add_argument("--warm", action="store_true", help="start the services once for all picks")
    args = parser.parse_args()
    if args.warm:
        with running_services() as session:
            outcomes = [one_pick(session, seed) for seed in range(args.picks)]
    else:
        outcomes = []
        for seed in range(args.picks):
            with running_services() as session:
                outcomes.append(one_pick(session, seed))
    held = sum(o["held"] for o in outcomes)
    write_results("box_centre", [row("cube box at the table centre, picks holding it", held, "of",
                                     f"{len(outcomes)} picks; issue 13: 1 of 10", picks=outcomes,
                                     fresh_services=not args.warm)],
                  notes="every service its own process, one router, loopback; 2 cores shared")


if __name__ == "__main__":
    main()
