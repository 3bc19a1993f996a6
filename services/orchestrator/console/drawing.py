"""What the operator console draws, computed from the data the workflow used: the geometry in
pixels of the task's image (view pose 0's first frame) and in B for the 3-D view.

Everything here is plain numpy and OpenCV; the page only draws the numbers it is sent, so a test
can compare a drawn grasp with the projection of the pose the workflow executed.

* the mask (Fig. 7.2): its outlines as an SVG path, filled; on path a, where nothing is segmented,
  the fused object cloud's points projected in its place;
* the known object's model at its located pose (Fig. 4.8): its points projected;
* each grasp (Fig. 7.3): the 12 edges of every collision box (fingers, housing, forearm) and the
  fingertip line, in pixels; the initial grasp red and dashed, the refined one green and solid;
* the 3-D view: the fused object and scene clouds in B, thinned for the page, and the boxes' corners.
"""
from __future__ import annotations

import base64

import cv2
import numpy as np

from schemas.grasp import Grasp
from schemas.orchestrator import TaskView, WorkflowEvent
from schemas.quality import CollisionBox
from schemas.sensing import PointCloud
from services.core.frames import project_to_image
from services.core.gripper import BOX_EDGES

#: Colours of Fig. 7.3: the initial grasp red, the refined one green (RGB). The mask and model
#: colours are the page's (console.css).
INITIAL_RGB = (220, 20, 20)
REFINED_RGB = (0, 170, 60)
#: The 3-D view draws at most this many points per cloud [choice: smooth rotation in a tablet's
#: browser]; the page says how many the cloud had.
PAGE_CLOUD_MAX_POINTS = 3000


def data_url_jpeg(rgb: np.ndarray, quality: int = 85) -> str:
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(jpg.tobytes()).decode("ascii")


def mask_outline(mask: np.ndarray) -> str:
    """(H, W) bool -> an SVG path (even-odd fill) of the mask's outlines, holes included, to the
    pixel: a few hundred bytes where a PNG of the image costs milliseconds to encode."""
    contours, _ = cv2.findContours(np.asarray(mask, dtype=np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    return " ".join("M" + " L".join(f"{x} {y}" for x, y in c.reshape(-1, 2)) + " Z" for c in contours if len(c) >= 2)


def project(view: TaskView, points_base: np.ndarray) -> np.ndarray:
    """(N, 3) in B -> (N, 3) of (u, v, z) in the task's image."""
    return project_to_image(view.intrinsics, view.T_base_cam.matrix(), points_base)


def points_px(view: TaskView, cloud: PointCloud) -> dict:
    """A cloud's points where view 0 sees them (in front of the camera, inside the image) as base64
    of little-endian int16 (u, v) pairs, for the page to dot onto the image: the located model
    (Fig. 4.8), or the fused object cloud (on path a, where nothing was segmented)."""
    k = view.intrinsics
    uvz = project(view, cloud.points_m)
    u, v = np.round(uvz[:, 0]), np.round(uvz[:, 1])
    inside = (uvz[:, 2] > 0) & (u >= 0) & (u < k.width_px) & (v >= 0) & (v < k.height_px)
    uv = np.unique(np.column_stack((u[inside], v[inside])).astype("<i2"), axis=0)   # one dot per pixel
    return {"count": int(len(uv)), "uv_i16": base64.b64encode(uv.tobytes()).decode("ascii")}


def box_edges_px(view: TaskView, box: CollisionBox) -> list[list[float]]:
    """The 12 edges of a collision box in the image, each [u1, v1, u2, v2]; edges with an end
    behind the camera are left out (a box cannot be drawn there)."""
    uvz = project(view, box.corners_base)
    return [[round(float(uvz[a, 0]), 2), round(float(uvz[a, 1]), 2), round(float(uvz[b, 0]), 2), round(float(uvz[b, 1]), 2)]
            for a, b in BOX_EDGES if uvz[a, 2] > 0 and uvz[b, 2] > 0]


def fingertips_base(grasp: Grasp) -> np.ndarray:
    """(2, 3) in B: the two fingertip centres of a grasp, its width apart along x_G."""
    T = grasp.pose.matrix()
    half = grasp.width_m / 2.0
    return np.array([T[:3, :3] @ [-half, 0, 0] + T[:3, 3], T[:3, :3] @ [half, 0, 0] + T[:3, 3]])


def grasp_drawing(view: TaskView, which: str, grasp: Grasp, boxes: list[CollisionBox]) -> dict:
    """One grasp for the page: its boxes' edges and fingertip line in pixels, its corners in B."""
    tips = project(view, fingertips_base(grasp))
    centre = project(view, np.asarray(grasp.pose.position_m)[None])[0]
    rgb = INITIAL_RGB if which == "initial" else REFINED_RGB
    return {"which": which, "colour": "#%02x%02x%02x" % rgb, "score": round(grasp.score, 3),
            "width_m": grasp.width_m, "position_m": [round(float(c), 4) for c in grasp.pose.position_m],
            "centre_px": [round(float(centre[0]), 2), round(float(centre[1]), 2)],
            "fingertips_px": [[round(float(u), 2), round(float(v), 2)] for u, v, _ in tips],
            "boxes": [{"name": b.name, "edges_px": box_edges_px(view, b),
                       "corners_m": np.round(b.corners_base, 4).tolist()} for b in boxes]}


def thin_cloud(cloud: PointCloud, max_points: int = PAGE_CLOUD_MAX_POINTS) -> dict:
    """A cloud for the 3-D view: at most ``max_points`` of its points (an even stride, so the shape
    stays) as base64 of little-endian float32 xyz (a JavaScript Float32Array; a JSON list of
    numbers costs ten times more to write and to read), and how many it had."""
    points = np.asarray(cloud.points_m, dtype="<f4")
    step = max(1, int(np.ceil(len(points) / max_points)))
    thinned = np.ascontiguousarray(points[::step])
    return {"frame": cloud.frame, "total": int(len(points)), "count": int(len(thinned)),
            "xyz_f32": base64.b64encode(thinned.tobytes()).decode("ascii")}


def event_for_page(event: WorkflowEvent, view: TaskView | None) -> dict:
    """A workflow event as the page's JSON: what it says, and what it shows drawn in ``view`` (the
    task's image, from its scan event)."""
    out: dict = {"type": "event", "task_id": event.task_id, "stage": event.stage, "status": event.status,
                 "seconds": round(event.seconds, 3), "message": event.message, "path": event.path, "name": event.name,
                 "stamp_s": event.stamp_s}
    if event.view is not None:
        out["view"] = {"frame_id": event.view.frame_id, "width_px": event.view.intrinsics.width_px,
                       "height_px": event.view.intrinsics.height_px}
    if event.mask is not None:
        out["mask_path"] = mask_outline(event.mask)
        out["mask_area_px"] = int(np.count_nonzero(event.mask))
    if event.cloud is not None:
        out["cloud"] = thin_cloud(event.cloud)
    if event.scene is not None:
        out["scene"] = thin_cloud(event.scene)
    if view is None:
        return out
    if event.model is not None:
        out["model_px"] = points_px(view, event.model)
    if event.cloud is not None and event.stage == "fuse":
        out["cloud_px"] = points_px(view, event.cloud)
    grasps = []
    if event.initial is not None:
        grasps.append(grasp_drawing(view, "initial", event.initial, event.boxes_initial))
    if event.refined is not None:
        grasps.append(grasp_drawing(view, "refined", event.refined, event.boxes_refined))
    if grasps:
        out["grasps"] = grasps
    return out
