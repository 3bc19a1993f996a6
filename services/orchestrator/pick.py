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
from concurrent.futures import Future

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmState
from schemas.errors import HitlError, Unavailable
from schemas.orchestrator import ConfirmReply, ConfirmRequest, TaskReply, TaskRequest, WorkflowEvent
from schemas.sim import GroundTruth, GroundTruthRequest
from services.common.client import call
from services.common.watch import LOST_TOGETHER_S, ServiceWatch

#: Longest a whole task may take, confirmation included (s).
TASK_TIMEOUT_S = 600.0
#: Longest a release may take (s): a transit, the way down, opening and the retreat, each bounded
#: by the arm's own timeouts; this only bounds the wait for the reply (hitl release, the demo, the console).
RELEASE_TIMEOUT_S = 120.0


#: Longest the closed-gripper ground truth may still be on its way when the task has answered (s).
SNAPSHOT_TIMEOUT_S = 2.0
#: Which object moved most: translation plus this much per radian of rotation (1 rad ~ 5 cm) [choice].
ROTATION_WEIGHT_M_PER_RAD = 0.05


#: Longest the news of a service's death (its token gone) may trail its queries' end (s) [choice:
#: both travel the same router at once, so the token's follows within milliseconds].
DEATH_NEWS_S = 0.5


def call_while_alive(session: zenoh.Session, robot: str, service: str, key: str, request, reply_type, timeout_s: float):
    """``call()``, ended at once when ``service`` loses its liveliness token: a service killed
    mid-query is reported as what it is ("the orchestrator died during the task"), not as the
    "nobody serves ..." its vanished queryable leaves behind."""
    died = threading.Event()
    watch = ServiceWatch(session, robot, {service}, lambda name: died.set())
    outcome: Future = Future()

    def run() -> None:
        try:
            outcome.set_result(call(session, key, request, reply_type, timeout_s))
        except BaseException as exc:  # handed to the waiting caller below
            outcome.set_exception(exc)

    threading.Thread(target=run, name=f"call:{key}", daemon=True).start()
    def death() -> Unavailable:
        # A lost router takes every token at once; a dead process only its own.
        time.sleep(LOST_TOGETHER_S)   # the other tokens' news, if it was the router that went
        if not watch.alive():
            return Unavailable(f"the link to the system was lost during the task (no service is reachable); the "
                               f"motion service stops the arm when its commander is gone", service=service,
                               cause="link_lost")
        return Unavailable(f"the {service} died during the task (its process ended); the motion service "
                           f"stops the arm when its commander is gone", service=service, cause="service_died")

    try:
        while not outcome.done():
            if died.wait(0.02):
                raise death()
        try:
            return outcome.result()
        except Unavailable:
            # The query's end (no reply) can overtake the token's: a moment tells a death apart.
            if died.wait(DEATH_NEWS_S) or service not in watch.alive():
                raise death() from None
            raise
    finally:
        watch.close()


class MovementProbe:
    """How much the grasp moved the objects (the simulated world only): the ground truth when
    execution starts, and right after the gripper has closed the card motion since then, which the
    simulator measures (sec. 8.3.1) so that nothing here depends on it."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session, self.robot = session, robot
        self.before: GroundTruth | None = None
        self.closed: GroundTruth | None = None
        self._closing = False
        self._taking: threading.Thread | None = None
        self._subscriber = session.declare_subscriber(keys.ARM_STATE.key(robot), self._on_state)

    def snapshot(self, since: GroundTruth | None = None) -> GroundTruth | None:
        request = GroundTruthRequest(motion_since=since.objects if since is not None else None)
        try:
            return call(self.session, keys.SIM_GROUND_TRUTH.key(self.robot), request, GroundTruth, SNAPSHOT_TIMEOUT_S)
        except HitlError:
            return None

    def execution_started(self) -> None:
        self.before, self._closing = self.snapshot(), False

    def _on_state(self, sample: zenoh.Sample) -> None:
        if self.before is None or self._taking is not None:
            return
        state = codec.decode(sample.payload.to_bytes(), ArmState)
        if state.gripper_width_cmd_m == 0.0 and state.gripper_moving:
            self._closing = True
        elif self._closing and not state.gripper_moving:
            self._taking = threading.Thread(target=self._take_closed, daemon=True)  # not on a zenoh thread
            self._taking.start()

    def _take_closed(self) -> None:
        self.closed = self.snapshot(since=self.before)

    def movement(self, name: str | None) -> dict:
        """translation_m, rotation_deg, tilt_m of the object that moved most, or {}."""
        if self._taking is not None:
            self._taking.join(SNAPSHOT_TIMEOUT_S)
        if self.closed is None:
            return {}
        moved = [o for o in self.closed.objects if o.motion is not None]
        if not moved:
            return {}
        most = max(moved, key=lambda o: o.motion.translation_m + o.motion.rotation_rad * ROTATION_WEIGHT_M_PER_RAD)
        return {"translation_m": most.motion.translation_m, "rotation_deg": float(np.degrees(most.motion.rotation_rad)),
                "tilt_m": most.motion.tilt_m, "moved_object": most.name}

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
        took = "        " if event.status == "progress" else f"{event.seconds:6.2f} s"   # progress: not over yet
        say(f"  {event.stage:<8} {event.status:<8} {took}{detail}")

    def ask(event: WorkflowEvent) -> None:
        p = event.refined.pose.position_m if event.refined else None
        say(f"refined grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, score {event.refined.score:.2f}" if p else "grasp ready")
        answer = "y"
        if not request.auto_confirm:
            print("execute this grasp? [y/N] ", end="", flush=True, file=sys.stderr)
            answer = sys.stdin.readline().strip().lower()
        try:
            call(session, keys.ORCHESTRATOR_CONFIRM.key(robot), ConfirmRequest(task_id=event.task_id, accept=answer == "y"),
                 ConfirmReply, 5.0)
        except HitlError as exc:   # the task ended meanwhile (its end is reported by the main thread)
            print(f"hitl pick: the answer was not taken: {exc}", file=sys.stderr, flush=True)

    subscriber = session.declare_subscriber(keys.ORCHESTRATOR_EVENTS.key(robot), on_event)
    start = time.monotonic()
    try:
        reply = call_while_alive(session, robot, "orchestrator", keys.ORCHESTRATOR_TASK.key(robot), request, TaskReply,
                                 TASK_TIMEOUT_S)
    finally:
        subscriber.undeclare()
    result = {"task_id": reply.task_id, "path": reply.path, "success": reply.success, "message": reply.message,
              "name": reply.name, "stages_s": {s.stage: round(s.seconds, 4) for s in reply.stages},
              "total_s": round(time.monotonic() - start, 3)}
    if probe is not None:
        result |= probe.movement(reply.name)
        probe.close()
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        if reply.path == "b2":   # no grasp was executed: the message says why and what to do now
            say(f"{reply.message} (path b2)")
        else:
            say(f"{'success' if reply.success else 'failed'} on path {reply.path}: {reply.message}")
        if "translation_m" in result:
            say(f"object moved {result['translation_m'] * 1000:.1f} mm, turned {result['rotation_deg']:.1f} deg, "
                f"tilted {result['tilt_m'] * 1000:.1f} mm while the gripper closed")
    # Success is the gripper holding the object; only an explicit --assisted asked for path b2.
    return 0 if reply.success or (request.assisted and reply.path == "b2") else 1
