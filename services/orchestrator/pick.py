"""``hitl pick``: one grasping task from the command line, with progress, confirmation and a result.

    hitl pick --at U,V [--yes] [--json]                  the object at pixel (U, V) of view pose 0's image
    hitl pick --object NAME [--at U,V] [--yes] [--json]  a known object from the vision service's database

Without ``--yes`` the refined grasp is described and the user answers y (execute) or n (veto: the
task switches to the assisted velocity control). ``--json`` prints one JSON object: the path taken,
success, time per stage and, when the simulated world runs, how much the grasp moved the object
right after closing (translation, rotation about the vertical, tilt: the trial measures of sec. 8.3,
read from the simulator's ground truth for evaluation only).
"""
from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmState
from schemas.errors import HitlError
from schemas.orchestrator import ConfirmReply, ConfirmRequest, TaskReply, TaskRequest, WorkflowEvent
from schemas.sim import GroundTruth, GroundTruthRequest
from services.common.client import call
from services.common.watch import ServiceWatch

#: Longest a whole task may take, confirmation included (s).
TASK_TIMEOUT_S = 600.0


class MovementProbe:
    """Ground-truth card corners of the objects when execution starts and right after the gripper
    has closed (the simulated world only)."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session, self.robot = session, robot
        self.before: GroundTruth | None = None
        self.closed: GroundTruth | None = None
        self._closing = False
        self._subscriber = session.declare_subscriber(keys.ARM_STATE.key(robot), self._on_state)

    def snapshot(self) -> GroundTruth | None:
        try:
            return call(self.session, keys.SIM_GROUND_TRUTH.key(self.robot), GroundTruthRequest(), GroundTruth, 2.0)
        except HitlError:
            return None

    def execution_started(self) -> None:
        self.before, self._closing = self.snapshot(), False

    def _on_state(self, sample: zenoh.Sample) -> None:
        if self.before is None or self.closed is not None:
            return
        state = codec.decode(sample.payload.to_bytes(), ArmState)
        if state.gripper_width_cmd_m == 0.0 and state.gripper_moving:
            self._closing = True
        elif self._closing and not state.gripper_moving:
            threading.Thread(target=self._take_closed, daemon=True).start()  # not on a zenoh thread
            self._closing = False

    def _take_closed(self) -> None:
        if self.closed is None:
            self.closed = self.snapshot()

    def movement(self, name: str | None) -> dict:
        """translation_m, rotation_deg, tilt_m of the object that moved most, or {}."""
        from services.sim.trial import card_motion  # evaluation only: the sim's own measure

        if self.before is None or self.closed is None:
            return {}
        best = None
        for a, b in zip(self.before.objects, self.closed.objects):
            t, r, tilt = card_motion(a.card_corners_base, b.card_corners_base)
            if best is None or t + r * 0.05 > best[0] + best[1] * 0.05:
                best = (t, r, tilt, a.name)
        return {"translation_m": best[0], "rotation_deg": float(np.degrees(best[1])), "tilt_m": best[2],
                "moved_object": best[3]}

    def close(self) -> None:
        self._subscriber.undeclare()


def run_pick(session: zenoh.Session, robot: str, request: TaskRequest, as_json: bool) -> int:
    watch = ServiceWatch(session, robot)
    missing = watch.wait_for({"orchestrator", "motion", "arm", "camera"}, 10.0)
    sim = not watch.wait_for({"sim"}, 0.5)  # the simulated world runs: measure the object's movement
    watch.close()
    if missing:
        print(f"hitl pick: not running: {', '.join(sorted(missing))}", file=sys.stderr)
        return 3
    probe = MovementProbe(session, robot) if sim else None
    say = (lambda text: None) if as_json else (lambda text: print(text, flush=True))

    def on_event(sample: zenoh.Sample) -> None:
        event = codec.decode(sample.payload.to_bytes(), WorkflowEvent)
        if event.stage == "execute" and event.status == "started" and probe is not None:
            threading.Thread(target=probe.execution_started, daemon=True).start()
        if event.status == "awaiting_confirm":
            threading.Thread(target=ask, args=(event,), daemon=True).start()
            return
        if event.status == "started":
            return
        detail = f" ({event.message})" if event.message else ""
        say(f"  {event.stage:<8} {event.status:<8} {event.seconds:6.2f} s{detail}")

    def ask(event: WorkflowEvent) -> None:
        p = event.refined.pose.position_m if event.refined else None
        say(f"refined grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, score {event.refined.score:.2f}" if p else "grasp ready")
        answer = "y"
        if not request.auto_confirm:
            print("execute this grasp? [y/N] ", end="", flush=True, file=sys.stderr)
            answer = sys.stdin.readline().strip().lower()
        call(session, keys.ORCHESTRATOR_CONFIRM.key(robot), ConfirmRequest(task_id=event.task_id, accept=answer == "y"),
             ConfirmReply, 5.0)

    subscriber = session.declare_subscriber(keys.ORCHESTRATOR_EVENTS.key(robot), on_event)
    start = time.monotonic()
    try:
        reply = call(session, keys.ORCHESTRATOR_TASK.key(robot), request, TaskReply, TASK_TIMEOUT_S)
    finally:
        subscriber.undeclare()
    time.sleep(0.1)  # the closed-gripper snapshot may still be on its way
    result = {"task_id": reply.task_id, "path": reply.path, "success": reply.success, "message": reply.message,
              "name": reply.name, "stages_s": {s.stage: round(s.seconds, 4) for s in reply.stages},
              "total_s": round(time.monotonic() - start, 3)}
    if probe is not None:
        result |= probe.movement(reply.name)
        probe.close()
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        say(f"{'success' if reply.success else 'failed'} on path {reply.path}: {reply.message}")
        if "translation_m" in result:
            say(f"object moved {result['translation_m'] * 1000:.1f} mm, turned {result['rotation_deg']:.1f} deg, "
                f"tilted {result['tilt_m'] * 1000:.1f} mm while the gripper closed")
    return 0 if reply.success else 1
