"""Gripper collision: points inside the 2F-85's boxes at a pose, and the boxes' lowest point over a plane.

The one collision test of every service: the detector's candidate check (thousands of poses, swept
back along the approach), the refinement's point counts (one pose, or one pose shifted along y) and
the simulated arm's table check all call this module.

The boxes are those of ``services.core.gripper`` (Fig. 7.3): the two fingers at an opening, the
housing behind the palm and the forearm behind it, axis-aligned in the gripper frame G (z approach,
x closing, y along the finger width). A box set is a :class:`GripperBoxes`: lower and upper corners
per pose and per box, so that the fingers can sit at a different opening for each pose, and any
other box in G (the closing region, a finger's mid-plane) goes through the same test.

Poses are ``T_frame_gripper`` (K, 4, 4) (or one (4, 4), K = 1) and points are (N, 3) in the same
parent frame. Every result has one entry per pose.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.core.gripper import GRIPPER, Gripper2F85

BOX_NAMES = ("finger_pos_x", "finger_neg_x", "housing", "forearm")
"""The gripper's boxes in the order of :meth:`Gripper2F85.collision_boxes` (and of the box axis below)."""

SUB_BOX_M = 0.03
"""[choice] A box is searched for points in pieces at most this long: each piece's enclosing ball is
tight, so a KD-tree hands few points to the exact test."""
KD_TREE_MIN_PAIRS = 200_000
"""[choice] Pose-point pairs above which the points go into a KD-tree. Below it every point is
moved into every pose's G and tested directly: a tree on 18 k points costs 3 to 7 ms to build
(measured here), the direct test about 0.9 ms per pose on them, so one pose on a scene cloud (the
refinement) never pays for a tree and thousands of poses (the detector) always do."""


@dataclass(frozen=True)
class GripperBoxes:
    """Axis-aligned boxes in G: ``lo`` and ``hi`` (K, B, 3) corners per pose and box, metres."""

    lo: np.ndarray
    hi: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.ndim != 3 or lo.shape != hi.shape or lo.shape[2] != 3 or lo.shape[1] != len(self.names):
            raise ValueError(f"lo and hi must both be (K, B, 3) with B = {len(self.names)} names, "
                             f"got {lo.shape} and {hi.shape}")
        if np.any(hi < lo):
            raise ValueError("hi must not be below lo on any axis")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def shared(cls, lo: np.ndarray, hi: np.ndarray, names: tuple[str, ...]) -> "GripperBoxes":
        """One set of boxes, corners (B, 3), for every pose."""
        return cls(np.asarray(lo, float)[None], np.asarray(hi, float)[None], tuple(names))

    def __len__(self) -> int:
        return self.lo.shape[0]

    def pick(self, boxes: list[str]) -> "GripperBoxes":
        """Only the named boxes."""
        idx = [self.names.index(n) for n in boxes]
        return GripperBoxes(self.lo[:, idx], self.hi[:, idx], tuple(boxes))

    def for_poses(self, k: int) -> "GripperBoxes":
        """The same boxes for each of ``k`` poses (a shared set is repeated)."""
        if len(self) == k:
            return self
        if len(self) != 1:
            raise ValueError(f"{len(self)} box sets for {k} poses")
        return GripperBoxes(np.repeat(self.lo, k, 0), np.repeat(self.hi, k, 0), self.names)

    def take(self, poses: np.ndarray) -> "GripperBoxes":
        """The box sets of the given poses (index or boolean mask)."""
        return self if len(self) == 1 else GripperBoxes(self.lo[poses], self.hi[poses], self.names)


def gripper_boxes(opening_m: float | np.ndarray | None = None, *, sweep_m: float = 0.0,
                  gripper: Gripper2F85 = GRIPPER) -> GripperBoxes:
    """The fingers (+x, -x) at each opening (K,) (None: open at the stroke), the housing and the
    forearm, each swept back ``sweep_m`` along -z: the space the gripper passes through on its last
    straight stretch along the approach."""
    opening = np.atleast_1d(np.asarray(gripper.stroke_m if opening_m is None else opening_m, float))
    if opening.ndim != 1 or not np.all((opening >= 0) & (opening <= gripper.stroke_m)):
        raise ValueError(f"opening_m must be in [0, {gripper.stroke_m}] m, got {opening_m!r}")
    if not np.isfinite(sweep_m) or sweep_m < 0:
        raise ValueError(f"sweep_m must be >= 0, got {sweep_m!r}")
    closed = gripper.collision_boxes(0.0)
    lo = np.array([closed[n].lo for n in BOX_NAMES], float)
    hi = np.array([closed[n].hi for n in BOX_NAMES], float)
    lo[:, 2] -= sweep_m
    # A finger at opening w is the closed finger moved out by w / 2 (Gripper2F85.finger_box).
    shift = np.zeros((len(opening), len(BOX_NAMES), 3))
    shift[:, 0, 0], shift[:, 1, 0] = opening / 2, -opening / 2
    return GripperBoxes(lo[None] + shift, hi[None] + shift, BOX_NAMES)


def _poses(T_frame_gripper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_frame_gripper, float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"T_frame_gripper must be (4, 4) or (K, 4, 4), got {T.shape}")
    T = T.reshape(-1, 4, 4)
    return T[:, :3, :3], T[:, :3, 3]


def lowest_point_m(T_frame_gripper: np.ndarray, boxes: GripperBoxes, *,
                   normal: np.ndarray = (0.0, 0.0, 1.0), offset_m: float = 0.0) -> np.ndarray:
    """(K,) the lowest height over the plane ``normal . p + offset_m = 0`` (unit normal, up) that any
    box reaches at each pose: the support function of each box along -normal, no corner enumeration."""
    R, t = _poses(T_frame_gripper)
    boxes = boxes.for_poses(len(R))
    n = np.asarray(normal, float)
    a = np.einsum("kji,j->ki", R, n)[:, None, :]          # the normal in each pose's G
    return t @ n + offset_m + np.minimum(a * boxes.lo, a * boxes.hi).sum(-1).min(-1)


@dataclass(frozen=True)
class Hits:
    """The (pose, box, point) index triples with the point inside the box at the pose, each once
    (a ``first_hit`` search may list one twice and stops at a pose's first box)."""

    pose: np.ndarray
    box: np.ndarray
    point: np.ndarray
    n_poses: int
    n_boxes: int
    n_points: int

    def any(self) -> np.ndarray:
        """(K,) whether any point is inside any box."""
        return np.bincount(self.pose, minlength=self.n_poses) > 0

    def count(self) -> np.ndarray:
        """(K,) points inside at least one box (a point on the face two boxes share counts once)."""
        pairs = np.unique(self.pose * self.n_points + self.point)
        return np.bincount(pairs // max(self.n_points, 1), minlength=self.n_poses)

    def count_per_box(self) -> np.ndarray:
        """(K, B) points inside each box."""
        return np.bincount(self.pose * self.n_boxes + self.box,
                           minlength=self.n_poses * self.n_boxes).reshape(self.n_poses, self.n_boxes)

    def points_of(self, pose: int, box: int | None = None) -> np.ndarray:
        """Indices of the points inside one box (or any) at one pose, ascending."""
        sel = (self.pose == pose) if box is None else (self.pose == pose) & (self.box == box)
        return np.unique(self.point[sel])


def points_in_boxes(T_frame_gripper: np.ndarray, points: np.ndarray, boxes: GripperBoxes, *,
                    first_hit: bool = False) -> Hits:
    """Which points lie inside which box at each pose (faces included).

    With ``first_hit`` a pose is done at the first box found to hold a point and a point may be
    listed more than once: enough for :func:`any_point_in_boxes`, not for counts."""
    R, t = _poses(T_frame_gripper)
    boxes = boxes.for_poses(len(R))
    P = np.asarray(points, float).reshape(-1, 3)
    k, b, n = len(R), len(boxes.names), len(P)
    if k == 0 or n == 0:
        empty = np.zeros(0, np.int64)
        return Hits(empty, empty, empty, k, b, n)
    if k * n <= KD_TREE_MIN_PAIRS:
        # Few pairs: every point moved into every pose's G once; the boxes' common bounds drop most.
        p_G = (P[None] - t[:, None]) @ R                                  # R^T (p - t), (K, N, 3)
        pose, idx = np.nonzero(_inside(p_G, boxes.lo.min(1)[:, None], boxes.hi.max(1)[:, None]))
        q = p_G[pose, idx]
        found = []
        for box in range(b):
            inside = _inside(q, boxes.lo[pose, box], boxes.hi[pose, box])
            found.append((pose[inside], np.full(int(inside.sum()), box), idx[inside]))
        return _hits(found, k, b, n)
    # Many pairs: a KD-tree hands each pose's pieces of a box the points near them.
    tree = cKDTree(P)
    found = []
    done = np.zeros(k, bool)
    for box in range(b):
        todo = np.flatnonzero(~done) if first_hit else np.arange(k)
        if len(todo) == 0:
            break
        lo, hi = boxes.lo[:, box], boxes.hi[:, box]
        pose, idx = _kd_candidates(R, t, P, tree, lo, hi, todo)
        # The exact test, in G: R^T (p - t) inside [lo, hi].
        inside = _inside(np.einsum("nji,nj->ni", R[pose], P[idx] - t[pose]), lo[pose], hi[pose])
        pose, idx = pose[inside], idx[inside]
        if not first_hit:                                   # the pieces' balls overlap: each point once
            pair = np.unique(pose * n + idx)
            pose, idx = pair // n, pair % n
        found.append((pose, np.full(len(pose), box), idx))
        done[pose] = True
    return _hits(found, k, b, n)


def _hits(found: list[tuple[np.ndarray, np.ndarray, np.ndarray]], k: int, b: int, n: int) -> Hits:
    pose, box, idx = (np.concatenate(a).astype(np.int64) for a in zip(*found))
    return Hits(pose, box, idx, k, b, n)


def _inside(p_G: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The one box test: points (..., D) in G inside [lo, hi] (broadcast), faces included.
    Axis by axis: a reduction over a last axis of 3 costs numpy six times as much."""
    inside = (p_G[..., 0] >= lo[..., 0]) & (p_G[..., 0] <= hi[..., 0])
    for a in range(1, p_G.shape[-1]):
        inside &= (p_G[..., a] >= lo[..., a]) & (p_G[..., a] <= hi[..., a])
    return inside


def _kd_candidates(R, t, P, tree, lo, hi, todo):
    """(pose, point) pairs to test exactly: the points in the enclosing balls of the box's pieces (at
    most SUB_BOX_M long, so each ball is tight).

    Every pose's box is cut into the same number of pieces per axis; their size may differ by pose
    (a closing region as wide as each pose's opening)."""
    size = hi[todo] - lo[todo]
    m = np.maximum(1, np.ceil(size.max(0) / SUB_BOX_M - 1e-9)).astype(int)
    piece = size / m                                                      # (T, 3)
    radius = np.linalg.norm(piece, axis=1) / 2 * (1 + 1e-9) + 1e-12       # (T,)
    grid = np.stack(np.meshgrid(*(np.arange(j) + 0.5 for j in m), indexing="ij"), -1).reshape(-1, 3)
    centres_G = lo[todo, None] + grid[None] * piece[:, None]              # (T, S, 3)
    centres = (np.einsum("kij,ksj->ksi", R[todo], centres_G) + t[todo, None]).reshape(-1, 3)
    r = np.repeat(radius, len(grid))
    # Pieces whose ball misses the cloud's bounding box (most of a forearm up in the air) need no query.
    near = np.flatnonzero(_inside(centres, P.min(0) - r[:, None], P.max(0) + r[:, None]))
    if len(near) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lists = tree.query_ball_point(centres[near], r[near])
    lengths = np.fromiter(map(len, lists), np.int64, len(lists))
    idx = np.fromiter(itertools.chain.from_iterable(lists), np.int64, int(lengths.sum()))
    return todo[np.repeat(near // len(grid), lengths)], idx


def any_point_in_boxes(T_frame_gripper: np.ndarray, points: np.ndarray, boxes: GripperBoxes) -> np.ndarray:
    """(K,) whether any point lies inside any of the boxes at each pose."""
    return points_in_boxes(T_frame_gripper, points, boxes, first_hit=True).any()


def count_points_in_boxes(T_frame_gripper: np.ndarray, points: np.ndarray, boxes: GripperBoxes) -> np.ndarray:
    """(K,) how many points lie inside at least one of the boxes at each pose."""
    return points_in_boxes(T_frame_gripper, points, boxes).count()


def count_points_in_shifted_boxes(points_G: np.ndarray, boxes: GripperBoxes, shifts_m: np.ndarray,
                                  axis: int = 1) -> np.ndarray:
    """(S,) points inside at least one of the boxes (one set) after the gripper moves by each shift
    along its own ``axis`` (a point's coordinate in the moved G is the old one minus the shift).

    The y change of the coarse adjustment (sec. 6.2) asks this of one pose with the points already
    in its G: one test of the few points near the boxes, no pose per shift."""
    if len(boxes) != 1:
        raise ValueError(f"one set of boxes, got {len(boxes)}")
    shifts = np.asarray(shifts_m, float).reshape(-1)
    lo, hi = boxes.lo[0], boxes.hi[0]                              # (B, 3)
    P = np.asarray(points_G, float).reshape(-1, 3)
    other = [a for a in range(3) if a != axis]
    # Across the other two axes the shift changes nothing; along ``axis`` the box test
    # lo <= p - s <= hi reads s in [p - hi, p - lo]: one interval per point and box.
    reach_lo, reach_hi = lo.min(0), hi.max(0)                      # every box over the whole shift range
    reach_lo[axis] += min(shifts.min(initial=0.0), 0.0)
    reach_hi[axis] += max(shifts.max(initial=0.0), 0.0)
    P = P[_inside(P, reach_lo, reach_hi)]                          # most points: far from every box
    point, box = np.nonzero(_inside(P[:, None, other], lo[:, other], hi[:, other]))
    s_lo, s_hi = P[point, axis] - hi[box, axis], P[point, axis] - lo[box, axis]
    inside = np.zeros((len(shifts), len(P)), bool)
    for b in range(len(lo)):                                       # a point in two boxes counts once
        m = box == b
        inside[:, point[m]] |= (shifts[:, None] >= s_lo[m]) & (shifts[:, None] <= s_hi[m])
    return inside.sum(1)
