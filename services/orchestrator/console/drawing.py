"""What the operator console draws, computed from the data the workflow used: the geometry in
pixels of the task's image (view pose 0's first frame) and in B for the 3-D view.

Everything here is plain numpy and OpenCV; the page only draws the numbers it is sent, so a test
can compare a drawn grasp with the projection of the pose the workflow executed.

* the mask (Fig. 7.2): an RGBA PNG the size of the image, the object tinted, its outline opaque; on
  path a, where nothing is segmented, the fused object cloud's points in its place;
* the known object's model at its located pose (Fig. 4.8): its points projected, as an RGBA PNG;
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

#: Colours of Fig. 7.3 (initial red, refined green) and of the mask and model overlays, RGB.
INITIAL_RGB = (220, 20, 20)
REFINED_RGB = (0, 170, 60)
MASK_RGB = (0, 120, 255)
MODEL_RGB = (255, 200, 0)
#: Mask tint and outline opacity (0-255).
MASK_FILL_ALPHA, MASK_OUTLINE_ALPHA = 90, 255
#: The 3-D view draws at most this many points per cloud [choice: smooth rotation in a tablet's
#: browser]; the page says how many the cloud had.
PAGE_CLOUD_MAX_POINTS = 4000
#: Radius (px) of a projected model or object point.
MODEL_POINT_RADIUS_PX = 1


def data_url_png(rgba: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    if not ok:
        raise ValueError("PNG encoding failed")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def data_url_jpeg(rgb: np.ndarray, quality: int = 85) -> str:
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(jpg.tobytes()).decode("ascii")


def mask_overlay(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool -> (H, W, 4) RGBA: the object tinted, its outline opaque (2 px)."""
    mask = np.asarray(mask, dtype=bool)
    rgba = np.zeros((*mask.shape, 4), np.uint8)
    rgba[mask] = (*MASK_RGB, MASK_FILL_ALPHA)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(rgba, contours, -1, (*MASK_RGB, MASK_OUTLINE_ALPHA), 2)
    return rgba


def project(view: TaskView, points_base: np.ndarray) -> np.ndarray:
    """(N, 3) in B -> (N, 3) of (u, v, z) in the task's image."""
    return project_to_image(view.intrinsics, view.T_base_cam.matrix(), points_base)


def points_overlay(view: TaskView, cloud: PointCloud, rgb: tuple[int, int, int]) -> np.ndarray:
    """A cloud's points where view 0 sees them, as an RGBA image of the view's size: the located
    model (Fig. 4.8), or the fused object cloud (on path a, where nothing was segmented)."""
    k = view.intrinsics
    rgba = np.zeros((k.height_px, k.width_px, 4), np.uint8)
    uvz = project(view, cloud.points_m)
    inside = (uvz[:, 2] > 0) & (uvz[:, 0] >= 0) & (uvz[:, 0] < k.width_px) & (uvz[:, 1] >= 0) & (uvz[:, 1] < k.height_px)
    for u, v in np.round(uvz[inside, :2]).astype(int):
        cv2.circle(rgba, (int(u), int(v)), MODEL_POINT_RADIUS_PX, (*rgb, 255), -1)
    return rgba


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
    stays), with colours when it has them, and how many it had."""
    points = np.asarray(cloud.points_m, dtype=np.float64)
    step = max(1, int(np.ceil(len(points) / max_points)))
    out = {"frame": cloud.frame, "total": int(len(points)), "points_m": np.round(points[::step], 4).tolist()}
    if cloud.colors_rgb is not None:
        out["colors_rgb"] = np.asarray(cloud.colors_rgb[::step]).tolist()
    return out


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
        out["mask_png"] = data_url_png(mask_overlay(event.mask))
        out["mask_area_px"] = int(np.count_nonzero(event.mask))
    if event.cloud is not None:
        out["cloud"] = thin_cloud(event.cloud)
    if event.scene is not None:
        out["scene"] = thin_cloud(event.scene)
    if view is None:
        return out
    if event.model is not None:
        out["model_png"] = data_url_png(points_overlay(view, event.model, MODEL_RGB))
    if event.cloud is not None and event.stage == "fuse":
        out["cloud_png"] = data_url_png(points_overlay(view, event.cloud, MASK_RGB))
    grasps = []
    if event.initial is not None:
        grasps.append(grasp_drawing(view, "initial", event.initial, event.boxes_initial))
    if event.refined is not None:
        grasps.append(grasp_drawing(view, "refined", event.refined, event.boxes_refined))
    if grasps:
        out["grasps"] = grasps
    return out
