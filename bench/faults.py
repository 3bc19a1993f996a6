"""Faults mid-pick: ``python -m bench.faults`` (``make bench-faults``).

Every service its own process, one router, as in ``make demo``. For each fault: a pick starts, and
while the arm scans (its state says it moves) the fault strikes: kill -9 of one service's process
(vision, detect, refine, motion, the orchestrator, the simulated world), or the router closed and
opened again on the same port. Measured: how long until the task reports it (the task's reply or
error at the caller), how long until the arm is still, how long until the service is back (here
the harness restarts the process, as the supervisor does), and whether the next pick completes.
The router restart cuts this harness off too: what it hears of the arm after the restart is bounded
by its own reconnection, so for that fault the gripper's travel after the strike (last state heard
before, first still one after) and the simulated driver's own log line of when it braked are
recorded as well. Results: ``bench/results/faults.json``; a run of some faults (``--faults
router``) writes ``bench/results/faults_rerun.json``. The link between the two hosts cut mid-pick
is deploy/twohost.py's (two network namespaces).
"""
from __future__ import annotations

import argparse
import bisect
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import zenoh

from bench.common import RESULTS_DIR, row, write_results
from bench.load import LOG, start, wait_alive
from schemas import codec, keys
from schemas.driver import ArmState
from schemas.errors import HitlError
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskReply, TaskRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.router import open_router
from services.orchestrator.demo import demo_processes, stop_processes
from services.orchestrator.pick import call_while_alive

ROBOT = keys.DEFAULT_ROBOT
FAULTS = ("detect", "vision", "refine", "motion", "orchestrator", "sim", "router")
SCENE = (["box_small", "mug"], 4)
#: Where a run of some of the faults goes (``--faults router``), beside the full matrix's faults.json.
RERUN = "faults_rerun"


@dataclass(frozen=True)
class ArmSample:
    """One arm state as heard here."""

    at: float
    """When it arrived (``time.monotonic()`` of this process)."""
    position_m: np.ndarray
    """The gripper's position in B (``T_base_gripper``)."""
    speed_mps: float
    moving: bool


class Arm:
    """Every arm state heard, in order of arrival: what the arm did after a strike."""

    def __init__(self, session: zenoh.Session) -> None:
        self.samples: list[ArmSample] = []
        self._heard = threading.Condition()
        self._sub = session.declare_subscriber(keys.ARM_STATE.key(ROBOT), self._on)

    def _on(self, sample) -> None:
        s = codec.decode(sample.payload.to_bytes(), ArmState)
        heard = ArmSample(time.monotonic(), np.array(s.T_base_gripper.position_m), float(np.linalg.norm(
            s.twist_base[:3])), s.moving)
        with self._heard:
            self.samples.append(heard)
            self._heard.notify_all()

    def _since(self, t: float) -> list[ArmSample]:
        return self.samples[bisect.bisect_right(self.samples, t, key=lambda s: s.at):]

    def wait_moving(self, since: float, timeout_s: float) -> bool:
        """Whether a state arrived after ``since`` that says the arm moves (within ``timeout_s``)."""
        with self._heard:
            return self._heard.wait_for(lambda: bool(self.samples) and self.samples[-1].at > since and
                                        any(s.moving for s in self._since(since)), timeout_s)

    def after(self, struck: float, settle_s: float = 1.0, timeout_s: float = 10.0) -> dict:
        """What the arm did after ``struck``, once it has been still for ``settle_s`` (at most
        ``timeout_s`` from now): the last state heard before (position, speed), the first still one
        after which it did not move again (``arm_still_s`` after the strike, ``still_position_m``), the
        gripper's path between them (``travelled_m``: the sum of the steps between the states heard, so
        a silence counts as the straight line across it), when a state was heard again after the
        strike (``heard_again_s``), and how many new moves began after it (``moves_after``)."""
        def settled() -> bool:
            after = self._since(struck)
            return bool(after) and not after[-1].moving and \
                time.monotonic() - after[_first_still(after)].at >= settle_s

        with self._heard:
            self._heard.wait_for(settled, timeout_s)
            samples = list(self.samples)
        split = bisect.bisect_right(samples, struck, key=lambda s: s.at)
        before, after = samples[:split], samples[split:]
        out: dict = {"moving_at_strike": bool(before and before[-1].moving),
                     "speed_at_strike_mps": round(before[-1].speed_mps, 4) if before else None,
                     "heard_again_s": round(after[0].at - struck, 3) if after else None}
        if not after or after[-1].moving:
            return out | {"arm_still_s": None, "travelled_m": None, "moves_after": None}
        still = _first_still(after)
        path = before[-1:] + after[:still + 1]
        travelled = sum(float(np.linalg.norm(b.position_m - a.position_m)) for a, b in zip(path, path[1:]))
        heard = before[-1:] + after
        return out | {"arm_still_s": round(after[still].at - struck, 3), "travelled_m": round(travelled, 4),
                      "still_position_m": [round(float(x), 4) for x in after[still].position_m],
                      "moves_after": sum(b.moving and not a.moving for a, b in zip(heard, heard[1:]))}

    def close(self) -> None:
        self._sub.undeclare()


def _first_still(samples: list[ArmSample]) -> int:
    """The index of the first of the still states that end ``samples`` (which ends still)."""
    return next((i + 1 for i in range(len(samples) - 1, -1, -1) if samples[i].moving), 0)


def click(session: zenoh.Session) -> tuple[float, float]:
    objects, seed = SCENE
    call(session, keys.SIM_RESET.key(ROBOT), SimReset(seed=seed, objects=objects), SimScene, 60)
    call(session, keys.MOTION_VIEW.key(ROBOT), ViewRequest(index=0), ArmState, 60)
    ids = call(session, keys.SIM_GROUND_TRUTH.key(ROBOT), GroundTruthRequest(with_mask=True), GroundTruth, 30).instance_ids
    rows, cols = np.nonzero(ids == 1)
    call(session, keys.MOTION_VIEW.key(ROBOT), ViewRequest(index=1), ArmState, 60)  # the scan has far to go
    return float(np.median(cols)), float(np.median(rows))


def task(session: zenoh.Session, pixel) -> TaskReply:
    return call_while_alive(session, ROBOT, "orchestrator", keys.ORCHESTRATOR_TASK.key(ROBOT),
                            TaskRequest(pixel_uv=pixel, auto_confirm=True), TaskReply, 300)


def retry(fn, timeout_s: float = 60.0):
    """``fn()`` again while the system is still coming back (a restarted service, a router)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return fn()
        except HitlError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def one_fault(fault: str, session: zenoh.Session, procs: dict, endpoint: str, router_box: list) -> dict:
    processes = demo_processes()
    pixel = retry(lambda: click(session))
    arm = Arm(session)
    outcome: dict = {}

    def run() -> None:
        try:
            reply = task(session, pixel)
            outcome.update(report=f"reply: success={reply.success} {reply.message}")
        except HitlError as exc:
            outcome.update(report=f"error: {exc.message}")
        outcome["at"] = time.monotonic()

    started = time.monotonic()
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    if not arm.wait_moving(started, 60):
        arm.close()
        return {"fault": fault, "error": "the arm never moved"}
    log_from = LOG.stat().st_size if LOG.exists() else 0
    struck, struck_unix = time.monotonic(), time.time()
    if fault == "router":
        router_box[0].close()
        router_box[0] = open_router(listen=[endpoint])
    else:
        os.kill(procs[fault].pid, signal.SIGKILL)
        procs[fault].wait()
    worker.join(60)
    result = {"fault": fault, "report": outcome.get("report"),
              "reported_s": round(outcome["at"] - struck, 3) if "at" in outcome else None,
              **arm.after(struck)}   # the stop may follow the report
    arm.close()
    if fault == "router":
        # This harness's own session went through the router: it heard nothing until it had
        # reconnected, so arm_still_s is when it heard the arm again, not when the arm stopped.
        result["arm_still_s_bounded_by"] = "the harness's reconnection to the restarted router (heard_again_s)"
        result["driver_braked_s"] = driver_braked_after(log_from, struck_unix)
    back_start = time.monotonic()
    if fault != "router":
        procs[fault] = start(processes[fault][0], endpoint)
    wait_alive(session, {s for _, names in processes.values() for s in names}, 120)
    result["back_s"] = round(time.monotonic() - back_start, 2)
    try:
        reply = retry(lambda: task(session, retry(lambda: click(session))))
        result["next_pick"] = f"success={reply.success} {reply.message}"
        result["next_pick_completed"] = True
    except HitlError as exc:
        result["next_pick"], result["next_pick_completed"] = f"error: {exc.message}", False
    print(result, flush=True)
    return result


def rerun_rows(rows: list[dict], faults: list[str]) -> list[dict]:
    """This rerun's rows, dated, and for the faults it did not run those of the rerun before."""
    path = RESULTS_DIR / f"{RERUN}.json"
    earlier = json.loads(path.read_text()) if path.exists() else {"results": []}
    then = earlier.get("machine", {}).get("date_utc")
    now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return [{"date_utc": then} | r for r in earlier["results"] if r.get("fault") and r["fault"] not in faults] + \
        [r | {"date_utc": now} for r in rows]


def with_summary(rows: list[dict]) -> list[dict]:
    return rows + [row("next pick completed after the fault", sum(bool(r.get("next_pick_completed")) for r in rows),
                       "of", f"{len(rows)} faults")]


def driver_braked_after(log_from: int, struck_unix: float) -> float | None:
    """When the simulated arm driver braked after the strike, by its own log line ("motion is gone:
    stopping the arm", in the services' log from byte ``log_from``), in seconds after
    ``struck_unix``; None without such a line. The log's clock has milliseconds."""
    with LOG.open("rb") as f:
        f.seek(log_from)
        for line in f.read().decode(errors="replace").splitlines():
            if " hitl.sim " in line and "is gone: stopping the arm" in line:
                at = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
                return round(at - struck_unix, 3)
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--faults", default=",".join(FAULTS), help=f"comma-separated, of {', '.join(FAULTS)}")
    args = p.parse_args(argv)
    faults = args.faults.split(",")
    if unknown := set(faults) - set(FAULTS):
        p.error(f"unknown fault(s) {', '.join(sorted(unknown))}: choose of {', '.join(FAULTS)}")
    processes = demo_processes()
    port = 17447 + os.getpid() % 1000
    endpoint = f"tcp/127.0.0.1:{port}"
    router_box = [open_router(listen=[endpoint])]
    procs = {name: start(module, endpoint) for name, (module, _) in processes.items()}
    results = []
    try:
        with zenoh.open(client_of(endpoint)) as session:
            wait_alive(session, {s for _, names in processes.values() for s in names}, 120)
            for fault in faults:
                results.append(one_fault(fault, session, procs, endpoint, router_box))
    finally:
        stop_processes(list(procs.values()))
        router_box[0].close()
    rows = [row(f"{r['fault']}: reported after", r.get("reported_s") or float("nan"), "s", "goal < 1 s", **r)
            for r in results]
    notes = "every service its own process, one router, loopback; the harness restarts a killed process as the " \
            "supervisor does"
    if set(faults) == set(FAULTS):
        write_results("faults", with_summary(rows), notes=notes)
    else:   # a rerun of some faults: faults_rerun.json, keeping the other faults' rows of an earlier rerun
        write_results(RERUN, with_summary(rerun_rows(rows, faults)),
                      notes=notes + "; a rerun of some faults: each row says when")
    return 0


if __name__ == "__main__":
    sys.exit(main())
