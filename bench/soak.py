"""Picks in a row through every service: ``python -m bench.soak`` (``make soak``; ``--quick``: 10).

Every service its own process, one router, as in ``make demo``; 200 seeded picks (the scenes of
bench/load.py, new seeds each round). Reported: picks completed and holding, every failure with
the message of its reply or error (a failure without one fails the soak), and the resident memory
(VmRSS) of each service after a warm-up (``WARMUP_PICKS``, half the picks at most) and at the
end: the growth must stay within ``RSS_GROWTH_BOUND_MB`` per process. Results: ``bench/results/soak.json``
(``soak_quick.json`` for ``--quick``).
"""
from __future__ import annotations

import argparse
import sys
import time

import zenoh

from bench.common import row, write_results
from bench.load import SCENES, start, wait_alive
from services.common.config import client_of
from services.common.router import locators, open_router
from services.orchestrator.demo import demo_processes, stop_processes

#: Largest growth of one service's resident memory from the end of the warm-up to the last pick
#: [choice: a leak of 0.5 MB a pick would cross it within 200 picks].
RSS_GROWTH_BOUND_MB = 100.0
#: Picks before the memory baseline: caches fill first (the camera's 32-frame ring, models loaded
#: on the first use of a path; measured: vision +120 MB at the first path-b1 pick, then flat).
WARMUP_PICKS = 10


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main(argv: list[str] | None = None) -> int:
    from bench.workflow import pick

    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("--picks", type=int, default=200)
    p.add_argument("--quick", action="store_true", help="10 picks")
    args = p.parse_args(argv)
    n = 10 if args.quick else args.picks
    processes = demo_processes()
    outcomes, rss_first, rss_last = [], {}, {}
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        procs = {name: start(module, endpoint) for name, (module, _) in processes.items()}
        try:
            with zenoh.open(client_of(endpoint)) as session:
                wait_alive(session, {s for _, names in processes.values() for s in names})
                for i in range(n):
                    objects, seed = SCENES[i % len(SCENES)]
                    seed += 1000 + 100 * (i // len(SCENES))
                    started = time.monotonic()
                    try:
                        reply, _ = pick(session, objects, seed)
                        o = {"seed": seed, "objects": objects, "completed": True, "holding": reply.success,
                             "path": reply.path, "message": reply.message}
                    except Exception as exc:  # recorded with its message; the soak goes on
                        o = {"seed": seed, "objects": objects, "completed": False, "holding": False,
                             "message": f"{type(exc).__name__}: {exc}"}
                    o["seconds"] = round(time.monotonic() - started, 2)
                    outcomes.append(o)
                    rss = {name: round(rss_mb(proc.pid), 1) for name, proc in procs.items()}
                    if i == min(WARMUP_PICKS, n // 2) - 1:
                        rss_first = rss
                    rss_last = rss
                    print(f"pick {i + 1}/{n}: {o} rss {rss}", flush=True)
        finally:
            stop_processes(list(procs.values()))
    growth = {name: round(rss_last[name] - rss_first[name], 1) for name in rss_first}
    unexplained = [o for o in outcomes if not o["holding"] and not o["message"]]
    rows = [
        row("picks completed", sum(o["completed"] for o in outcomes), "of", f"{n} picks", outcomes=outcomes),
        row("picks holding the object", sum(o["holding"] for o in outcomes), "of", f"{n} picks"),
        row("failures without a message", len(unexplained), "count", "0"),
        row(f"largest resident-memory growth of a service, pick {min(WARMUP_PICKS, n // 2)} to the last",
            max(growth.values()), "MB",
            f"bound {RSS_GROWTH_BOUND_MB:g} MB", growth_mb=growth, rss_first_mb=rss_first, rss_last_mb=rss_last),
    ]
    write_results("soak_quick" if args.quick else "soak", rows,
                  notes="every service its own process, one router, loopback; 2 shared cores")
    ok = not unexplained and max(growth.values()) <= RSS_GROWTH_BOUND_MB
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
