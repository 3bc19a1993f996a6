"""Simulated frames for the segmentation, selection and CLI tests, rendered once per test session.

Rendering costs about 0.3 s a frame and segmenting about 0.6 s, so every scene is built by a cached
function and shared by the test files that need it.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

from dataclasses import replace

import numpy as np

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.sim.objects import Geom, make_object
from services.sim.world import SimWorld
from services.core.frames import RGBD
from services.sim.evaluation import contact_gaps_m, look_at, touching_scene

#: Cluttered scenes where objects touch: (seed, objects). Mixed categories, a phone lying flat in each.
CLUTTER = ((11, ("mug", "cell_phone", "box_cube", "tennis_ball", "banana")),
           (14, ("bottle", "cell_phone", "cup", "box_long", "orange", "spoon")))
#: Camera views of each scene: (elevation deg, azimuth deg, distance m) around the cluster's centre.
VIEWS = ((80.0, 200.0, 0.42), (55.0, 120.0, 0.40))


@dataclass(frozen=True)
class View:
    frames: tuple[RGBD, ...]          # a burst at 30 fps
    instance_ids: tuple[np.ndarray, ...]
    names: tuple[str, ...]            # object id k (1-based) is names[k - 1]
    heights_m: tuple[float, ...]      # each object's height above the table (ground truth)
    gaps_m: tuple[float, ...]         # each object's smallest gap to another object

    def name_of(self, object_id: int) -> str:
        return self.names[object_id - 1]


@functools.lru_cache(maxsize=1)
def _world() -> SimWorld:
    return SimWorld()


def _view(world: SimWorld, center: np.ndarray, elevation_deg: float, azimuth_deg: float, distance_m: float,
          n_frames: int, gt) -> View:
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = center + distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    world.move_to(look_at(eye, center, world.T_gripper_cam), 0.5)
    assert world.run_until_idle()
    frames, instance_ids = world.capture_with_ids(n_frames)
    return View(tuple(frames), tuple(instance_ids),
                tuple(g.name for g in gt), tuple(float(g.bounds_base[1, 2] - g.bounds_base[0, 2]) for g in gt),
                tuple(contact_gaps_m(world)) if len(gt) > 1 else (np.inf,))


@functools.lru_cache(maxsize=None)
def mug_burst() -> View:
    """A mug alone at the table centre, seen from above at an angle, 5 frames."""
    world = _world()
    gt = world.reset(5, ["mug"], placement="center")
    center = gt[0].bounds_base.mean(axis=0) * [1, 1, 0]
    return _view(world, center, 70.0, 160.0, 0.38, 5, gt)


@functools.lru_cache(maxsize=None)
def clutter_views() -> tuple[View, ...]:
    """Every scene of CLUTTER from every VIEW, one frame each."""
    world = _world()
    out = []
    for seed, objects in CLUTTER:
        gt = touching_scene(world, seed, objects)
        center = np.mean([g.bounds_base.mean(axis=0) for g in gt], axis=0) * [1, 1, 0]
        out += [_view(world, center, *v, 1, gt) for v in VIEWS]
    return tuple(out)


#: One colour for every solid object of the uniform scene: only geometry can tell them apart.
UNIFORM_RGBA = (0.85, 0.85, 0.85, 1.0)
UNIFORM_SOLIDS = ("box_cube", "can", "box_tall", "cup", "bottle_small")
#: The uniform scene's phone: 4 mm thick, below what depth separates from the table at 0.4 m
#: (6 mm, geometry.HEIGHT_MIN_M), so only its colour shows it.
THIN_PHONE_M = (0.15, 0.072, 0.004)


@functools.lru_cache(maxsize=None)
def uniform_views() -> tuple[View, ...]:
    """Same-coloured solids touching each other and a phone too thin for depth, from every VIEW."""
    world = _world()
    rng = np.random.default_rng(21)
    specs = [replace(make_object(name, rng), rgba=UNIFORM_RGBA) for name in UNIFORM_SOLIDS]
    sx, sy, sz = THIN_PHONE_M
    phone = replace(make_object("cell_phone", rng), name="thin_phone",
                    geoms=(Geom("box", (sx / 2, sy / 2, sz / 2), (0, 0, sz / 2)),), rgba=(0.08, 0.08, 0.1, 1.0))
    gt = touching_scene(world, 21, specs + [phone])
    center = np.mean([g.bounds_base.mean(axis=0) for g in gt], axis=0) * [1, 1, 0]
    return tuple(_view(world, center, *v, 1, gt) for v in VIEWS)


#: A toothbrush lying on the table (its handle 8-10 mm high, about 17 px wide) seen from view pose
#: 0, as in `make eval`'s HitL scene 4, where the model-free segmenter found nothing (issue 13).
TOOTHBRUSH_SEED = 1874364848


@functools.lru_cache(maxsize=None)
def toothbrush_from_view_pose_0() -> View:
    """The toothbrush scene seen from the motion service's view pose 0, one frame."""
    from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
    from services.motion.wiring import MotionConfig

    world = _world()
    gt = world.reset(TOOTHBRUSH_SEED, ["toothbrush"])
    view = MotionConfig().view_poses[0]
    world.move_to(Pose(parent=FRAME_BASE, child=FRAME_GRIPPER, position_m=view.position_m,
                       orientation_xyzw=view.orientation_xyzw).matrix(), 0.5)
    assert world.run_until_idle()
    frames, instance_ids = world.capture_with_ids(1)
    return View(tuple(frames), tuple(instance_ids), tuple(g.name for g in gt),
                tuple(float(g.bounds_base[1, 2] - g.bounds_base[0, 2]) for g in gt), (np.inf,))


@functools.lru_cache(maxsize=None)
def segmented(kind: str, index: int = 0, frame: int = 0):
    """The model-free segmenter's instances of a cached view's frame."""
    from services.vision.segmentation import make_segmenter

    view = mug_burst() if kind == "mug" else (uniform_views() if kind == "uniform" else clutter_views())[index]
    return tuple(make_segmenter().segment(view.frames[frame]))
