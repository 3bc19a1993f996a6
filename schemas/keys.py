"""Every Zenoh key of the system, in one place. Nothing else spells a key.

Layout: ``hitl/<robot>/<service>/<name>``. A service's queries and publications live under its own
name; each running service also holds the liveliness token ``hitl/<robot>/<service>/alive``.
``<robot>`` comes from the service config (default ``demo``), so several robots can share a
Zenoh network without seeing each other's traffic.

A :class:`QuerySpec` names a query and the message types it takes and answers; a
:class:`TopicSpec` names a publication and its message type. Services declare queryables and
publishers from these specs, and clients (``call()``, ``hitl call``) look up the types by key.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Generic, TypeVar

from schemas.base import Message
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, CaptureRequest, FramesRequest, RGBDBurst
from schemas.orchestrator import (CancelReply, CancelRequest, ConfirmReply, ConfirmRequest, TaskReply, TaskRequest,
                                  WorkflowEvent)
from schemas.vision import (DetectReply, DetectRequest, LocateReply, LocateRequest, ObjectsReply, ObjectsRequest,
                            SceneReply, SceneRequest, SegmentReply, SegmentRequest)
from schemas.motion import (AssistRequest, AssistState, ExecuteReply, ExecuteRequest, MotionStopReply, MotionStopRequest,
                            ReleaseReply, ReleaseRequest, TeleopInput, ViewRequest)
from schemas.quality import QualityReply, QualityRequest, RefineReply, RefineRequest
from schemas.sensing import RGBDFrame
from schemas.service import Health, HealthRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene

PREFIX = "hitl"
DEFAULT_ROBOT = "demo"

#: One Zenoh key chunk: no '/', no wildcards, no '@' (which '*' would not match).
CHUNK_PATTERN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")

#: The services of DESIGN.md; the drivers (``camera``, ``arm``: the simulated world or hardware);
#: and ``sim``, the simulated world's own keys (reset, ground truth).
SERVICES = ("vision", "detect", "refine", "motion", "orchestrator", "camera", "arm", "sim")

#: The eye-in-hand camera's name.
HAND_CAMERA = "hand"

Req = TypeVar("Req", bound=Message)
Rep = TypeVar("Rep", bound=Message)
Msg = TypeVar("Msg", bound=Message)


def check_chunk(value: str, what: str) -> str:
    if not isinstance(value, str) or not CHUNK_PATTERN.match(value):
        raise ValueError(f"{what} must be 1 to 64 characters of letters, digits, '_' or '-', got {value!r}")
    return value


@dataclass(frozen=True)
class QuerySpec(Generic[Req, Rep]):
    """A query ``hitl/<robot>/<service>/<name>`` taking ``request`` and answering ``reply``."""

    service: str
    name: str
    request: type[Req]
    reply: type[Rep]
    doc: str

    def key(self, robot: str) -> str:
        return f"{PREFIX}/{check_chunk(robot, 'robot name')}/{self.service}/{self.name}"


@dataclass(frozen=True)
class TopicSpec(Generic[Msg]):
    """A publication ``hitl/<robot>/<service>/<name>`` carrying ``message``."""

    service: str
    name: str
    message: type[Msg]
    doc: str
    control: bool = False
    """A control-loop stream (the arm state): sent ahead of bulk data on every link, and a
    congested link drops a stale sample rather than stall the loop that publishes it."""

    def key(self, robot: str) -> str:
        return f"{PREFIX}/{check_chunk(robot, 'robot name')}/{self.service}/{self.name}"


def health(service: str) -> QuerySpec[HealthRequest, Health]:
    """Every service answers ``hitl/<robot>/<service>/health``."""
    return QuerySpec(service, "health", HealthRequest, Health, "how the service is: version, machine, uptime")


def alive_key(robot: str, service: str) -> str:
    """The liveliness token a running service holds."""
    return f"{PREFIX}/{check_chunk(robot, 'robot name')}/{check_chunk(service, 'service name')}/alive"


def alive_pattern(robot: str) -> str:
    """Matches the liveliness tokens of every service of one robot."""
    return f"{PREFIX}/{check_chunk(robot, 'robot name')}/*/alive"


def service_of_alive_key(key: str) -> str:
    """The service name inside a liveliness token key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[3] != "alive":
        raise ValueError(f"not a liveliness key: {key!r}")
    return parts[2]


def camera_frames(camera: str = HAND_CAMERA) -> TopicSpec[RGBDFrame]:
    return TopicSpec("camera", f"{check_chunk(camera, 'camera name')}/rgbd", RGBDFrame, "the camera's frames as they come")


def camera_capture(camera: str = HAND_CAMERA) -> QuerySpec[CaptureRequest, RGBDBurst]:
    return QuerySpec("camera", f"{check_chunk(camera, 'camera name')}/capture", CaptureRequest, RGBDBurst,
                     "a burst of consecutive frames (for the 5-frame voting of sec. 4.2)")


def camera_frames_by_id(camera: str = HAND_CAMERA) -> QuerySpec[FramesRequest, RGBDBurst]:
    return QuerySpec("camera", f"{check_chunk(camera, 'camera name')}/frames", FramesRequest, RGBDBurst,
                     "frames of recent captures by id, from the driver's ring (not_found once they left it)")


QUALITY = QuerySpec("refine", "quality", QualityRequest, QualityReply,
                    "score planar grasp poses on an object silhouette (ch. 3)")
VISION_SEGMENT = QuerySpec("vision", "segment", SegmentRequest, SegmentReply,
                           "the object at a pixel: voted mask, name and votes over a burst (sec. 4.2)")
VISION_SCENE = QuerySpec("vision", "scene", SceneRequest, SceneReply,
                         "fuse views into object and scene clouds in the base frame (sec. 4.3)")
VISION_FRAMES = QuerySpec("vision", "frames", FramesRequest, RGBDBurst,
                          "frames by id from the vision service's ring, fetched from the camera once (for detect)")
VISION_LOCATE = QuerySpec("vision", "locate", LocateRequest, LocateReply,
                          "a named known object's pose, fitness and stored grasps by point-pair features (sec. 4.3)")
VISION_OBJECTS = QuerySpec("vision", "objects", ObjectsRequest, ObjectsReply,
                           "the names of the known-object database (a task's name is checked before the arm moves)")
DETECT_GRASPS = QuerySpec("detect", "grasps", DetectRequest, DetectReply,
                          "initial grasps near a pixel, best per direction category (ch. 5)")
ORCHESTRATOR_TASK = QuerySpec("orchestrator", "task", TaskRequest, TaskReply,
                              "grasp the object at a pixel or a known object, through Fig. 7.1")
ORCHESTRATOR_CONFIRM = QuerySpec("orchestrator", "confirm", ConfirmRequest, ConfirmReply,
                                 "accept or veto the grasp a task shows")
ORCHESTRATOR_CANCEL = QuerySpec("orchestrator", "cancel", CancelRequest, CancelReply, "stop the running task now")
ORCHESTRATOR_EVENTS = TopicSpec("orchestrator", "events", WorkflowEvent, "every stage of every task, for the GUI")
REFINE_GRASP = QuerySpec("refine", "grasp", RefineRequest, RefineReply,
                         "refine a grasp (or the default top-down one) against object and scene clouds (ch. 6)")
ARM_COMMAND = QuerySpec("arm", "command", ArmCommand, ArmCommandReply,
                        "move to a pose, follow a velocity (with a deadman), open or close the gripper, stop")
ARM_STATE = TopicSpec("arm", "state", ArmState, "the arm and gripper, at 100 Hz or more", control=True)
MOTION_EXECUTE = QuerySpec("motion", "execute", ExecuteRequest, ExecuteReply,
                           "execute a grasp: open, pre-grasp, approach, close, lift")
MOTION_RELEASE = QuerySpec("motion", "release", ReleaseRequest, ReleaseReply,
                           "put the held object down where it was picked: down to the grasp, open, retreat")
MOTION_VIEW = QuerySpec("motion", "view", ViewRequest, ArmState, "move the hand camera to a predefined view pose")
MOTION_STOP = QuerySpec("motion", "stop", MotionStopRequest, MotionStopReply,
                        "stop whatever the motion service is doing and brake the arm")
MOTION_ASSIST = QuerySpec("motion", "assist", AssistRequest, AssistState,
                          "start the assisted velocity control (sec. 7.2) on a selected point; motion/stop ends it")
MOTION_TELEOP = TopicSpec("motion", "teleop", TeleopInput, "the user's three inputs (c1, c2, c3) of sec. 7.2")
MOTION_ASSIST_STATE = TopicSpec("motion", "assist_state", AssistState, "mode and hint of the assisted velocity control")
SIM_RESET = QuerySpec("sim", "reset", SimReset, SimScene, "lay out a seeded scene (simulated world only)")
SIM_GROUND_TRUTH = QuerySpec("sim", "ground_truth", GroundTruthRequest, GroundTruth,
                             "object poses and masks, for evaluation only (simulated world only)")

#: Every query of the system, by (service, name). Issues add their queries here.
QUERIES: tuple[QuerySpec, ...] = tuple(health(s) for s in SERVICES) + (
    VISION_SEGMENT, VISION_SCENE, VISION_LOCATE, VISION_FRAMES, VISION_OBJECTS, DETECT_GRASPS, QUALITY, REFINE_GRASP,
    ORCHESTRATOR_TASK, ORCHESTRATOR_CONFIRM, ORCHESTRATOR_CANCEL, camera_capture(), camera_frames_by_id(), ARM_COMMAND, MOTION_EXECUTE, MOTION_VIEW, MOTION_STOP, MOTION_ASSIST,
    MOTION_RELEASE, SIM_RESET, SIM_GROUND_TRUTH)

#: Every publication of the system.
TOPICS: tuple[TopicSpec, ...] = (camera_frames(), ARM_STATE, MOTION_TELEOP, MOTION_ASSIST_STATE, ORCHESTRATOR_EVENTS)


def find_query(key: str, robot: str = DEFAULT_ROBOT) -> QuerySpec:
    """The spec of a query given as a full key (``hitl/demo/refine/health``) or relative to the
    robot (``refine/health``)."""
    parts = key.strip("/").split("/")
    if parts[0] == PREFIX:
        if len(parts) < 3:
            raise KeyError(f"{key!r} is not a query key of the form {PREFIX}/<robot>/<service>/<name>")
        parts = parts[2:]
    service, name = parts[0], "/".join(parts[1:])
    for spec in QUERIES:
        if spec.service == service and spec.name == name:
            return spec
    known = ", ".join(f"{s.service}/{s.name}" for s in QUERIES)
    raise KeyError(f"no query {service}/{name}; known queries: {known}")


def robot_of_key(key: str) -> str | None:
    parts = key.strip("/").split("/")
    return parts[1] if parts[0] == PREFIX and len(parts) > 1 else None
