"""The default segmentation backend: instance masks from RGB-D without learned weights.

1. Geometry (``geometry.py``): the depth noise, the support plane, depth jumps, concave creases.
2. Pieces: the pixels above the support, cut at jumps, creases and colour edges, fall apart into
   connected pieces; each piece of at least ``min_piece_area_m2`` is a seed. Touching objects come
   apart here: where two objects touch, their surfaces meet at a jump or a concave crease.
3. Flat objects that depth cannot separate from the support (a phone or a spoon lying flat): pixels
   whose colour differs from the support's local colour (a median over a large window, objects
   left out) are seeds too; so are those of a raised part that the cuts left without any seed
   (a toothbrush's narrow handle), there cut only at colour edges and depth jumps.
4. Growing back: a watershed over the colour gradient (jumps and creases raised) grows the seeds
   and the support over the cut bands and the depth holes, so mask boundaries follow colour edges.
5. Merging (``merging.py``): neighbouring pieces of one object join (a cup's inside, a handle,
   a label); pieces too small to be an object are dropped.
6. Structures out: a merged piece larger than any graspable object
   (``services.core.support.MAX_OBJECT_EXTENT_M``), one whose surface runs on below the support
   without a depth jump (a robot's base or a table leg rising from the floor, the table's own edge)
   or one whose footprint on the plane is not on the support (a shelf or a board beside the table,
   what lies past its edge: the image shows what is beneath the plane where the footprint would
   be) is background.
7. Refining (GrabCut, OpenCV): each mask's rim is re-decided by colour models of the object and its
   surroundings, the mask's core kept as object and the other instances kept out.
8. Naming (``shape_classes.py``): a shape class and a confidence per instance.

Any frame size: frames wider than ``working_width_px`` are processed at that width (intrinsics
scaled) and the masks returned at full size. ``segment_at`` (a user's click) fits the support under
the clicked object (``services.core.support.fit_support_under_click``, as the detector does),
segments only the window holding what stands above it connected to the click, and refines and
names only the instances near the click. The same frame gives the same masks every
time: RANSAC and GrabCut are seeded per call.

Measured on simulated clutter (``bench/vision.py``): mean IoU of clicked objects about 0.95 where
objects touch (GrabCut adds about 0.01 on the simulated D435 and 0.03 with three times its depth
noise); the issue's reference on a real frame was 0.3 for plane fit + clustering and 0.75-0.8 for
cuts + colour watershed + GrabCut.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import cv2
import numpy as np
from scipy import ndimage as ndi
from skimage.segmentation import watershed

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.core.support import MAX_OBJECT_EXTENT_M
from services.vision.segmentation.base import Instance, Segmenter, bbox_of
from services.vision.segmentation.geometry import DepthGeometry, analyze_depth, jump_threshold_m
from services.vision.selection import USER_POINT_RADIUS_PX
from services.vision.segmentation.merging import MergeRules, merge_pieces
from services.vision.segmentation.shape_classes import ShapeClassifier

BACKGROUND = 0      # label of the support and everything that is not an object, in the returned labels
_SEED_BACKGROUND = 1  # the same during the watershed, where 0 means "not yet labelled"
#: GrabCut draws its initial colour clusters from OpenCV's global RNG: seeded before every call, so
#: the same frame gives the same mask whatever ran before.
GRABCUT_RNG_SEED = 0
#: [choice] Context around a click's window (px at the working resolution): GrabCut's 15 px margin
#: plus the crease test's reach (2 x 5 px baseline + the 7 px normals window) and a few to spare.
CLICK_CONTEXT_PX = 32


@dataclass(frozen=True)
class ModelFreeConfig:
    """Thresholds of the model-free segmenter (the geometry's are constants in ``geometry.py``)."""

    lightness_weight: float = 0.5
    """L* counts half in every colour distance: shading and shadows change lightness more than chroma."""
    colour_smooth_sigma_px: float = 1.0
    """Gaussian applied before colour differences, against sensor noise and JPEG-like artefacts."""
    colour_edge_de: float = 14.0
    """A colour edge: the weighted Lab difference across 2 px exceeds this (CIE76 units; about 2.3
    just-noticeable differences is 5, so 14 is a clearly visible edge, not shading)."""
    min_piece_area_m2: float = 1.5e-4
    """A seed piece covers at least 1.5 cm^2 (at its depth): smaller fragments are grown over instead."""
    min_instance_area_m2: float = 2e-4
    """An instance covers at least 2 cm^2, a tenth of a spoon; smaller leftovers are background."""
    support_colour_window_m: float = 0.35
    """The support's local colour is the median over a window this wide on the support (over twice a
    phone's 16 cm, so a flat object never fills half of it and the median stays the support's)."""
    support_colour_scale: int = 4
    """... computed at 1/4 resolution (the support's colour varies slowly)."""
    object_margin_px: int = 15
    """Support pixels this close to an object (above the support) are left out of the support colour."""
    flat_object_de: float = 16.0
    """A support-height pixel this far (weighted Lab) from the local support colour belongs to a flat object.
    A shadow darkens by up to about 30 L*: 15 after weighting, below this."""
    support_seed_share: float = 0.7
    """Support pixels within this share of ``flat_object_de`` of the support colour seed the background."""
    geometric_edge_elevation: float = 30.0
    """Added to the watershed's colour gradient on creases, twice on jumps (about two and four colour
    edges): seeds flood across geometric edges last and meet on a jump where there is one."""
    grabcut_iterations: int = 1
    """GrabCut iterations refining each mask (0: no refinement). One: 2 or 3 changed the mean IoU on
    simulated clutter by less than 0.001 and cost 2 or 3 times as much."""
    grabcut_rim_px: int = 5
    """GrabCut re-decides a rim this wide on both sides of each mask's boundary (3 mm at 0.4 m: the
    depth holes and the colour-depth misregistration at edges); inside it stays object, beyond it not."""
    grabcut_margin_px: int = 15
    """Context around each mask's box that GrabCut's colour models see."""
    working_width_px: int = 640
    """[choice] Frames wider than this are segmented at this width (intrinsics scaled) and the masks
    returned at full size: the D435's 640x480 is what every threshold here was measured on, and a
    1280x720 frame at full size costs four times as long for masks no user can tell apart."""
    max_object_extent_m: float = MAX_OBJECT_EXTENT_M
    """A piece larger than this in any direction (along the support, or its height above it) is a
    structure, not an object: the core's bound on a graspable object (services/core/support.py)."""
    rising_share: float = 0.1
    """[choice] A piece whose boundary runs on below the support without a depth jump along more
    than this share of it rises from below the table (a robot's base, a leg, the table's edge): an
    object standing on the table meets it at a crease and what lies beyond the table at a jump, so
    the share is 0 but for noise at a few pixels."""
    max_beyond_share: float = 0.3
    """[choice] A piece stands on the support when its footprint (its points dropped onto the plane)
    is seen as support or hidden behind something nearer; where more than this share of the
    footprint shows what lies beneath the plane instead (the floor past the table's edge), the
    support ends before it: a shelf or a board beside the table, a profile beyond its edge."""
    footprint_points: int = 2000
    """[choice] Points of a piece whose footprint is looked at (a random-free stride over them)."""
    merge: MergeRules = field(default_factory=MergeRules)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "merge" and not value >= 0:  # grabcut_iterations may be 0: no refinement
                raise ValueError(f"{f.name} must be >= 0, got {value}")
        for name in ("colour_smooth_sigma_px", "support_colour_window_m", "support_colour_scale",
                     "working_width_px", "max_object_extent_m", "rising_share", "max_beyond_share",
                     "footprint_points"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Labelling:
    """The per-pixel result: ``labels`` (H, W) int32, 0 = background, k > 0 one label per instance."""

    labels: np.ndarray
    geometry: DepthGeometry
    window: tuple[slice, slice] = (slice(None), slice(None))
    """(rows, cols) of the frame that ``labels`` and ``geometry`` cover (all of it, but at a click)."""


def working_frame(frame: RGBD, width_px: int) -> RGBD:
    """``frame`` scaled down to ``width_px`` wide (itself when no wider), intrinsics scaled with it.
    Depth is sampled, not averaged: a mean across an occlusion edge would invent depths between."""
    h, w = frame.depth_m.shape
    if w <= width_px:
        return frame
    size = (int(width_px), max(int(round(h * width_px / w)), 1))
    sx, sy = size[0] / w, size[1] / h
    k = frame.intrinsics
    # Pixel centres scale about the image corner: c' = (c + 0.5) s - 0.5.
    intrinsics = Intrinsics(width_px=size[0], height_px=size[1], fx_px=k.fx_px * sx, fy_px=k.fy_px * sy,
                            cx_px=(k.cx_px + 0.5) * sx - 0.5, cy_px=(k.cy_px + 0.5) * sy - 0.5)
    return RGBD(color_rgb=cv2.resize(frame.color_rgb, size, interpolation=cv2.INTER_AREA),
                depth_m=cv2.resize(frame.depth_m.astype(np.float32), size, interpolation=cv2.INTER_NEAREST),
                intrinsics=intrinsics, T_base_cam=frame.T_base_cam, stamp_s=frame.stamp_s, camera=frame.camera, source=frame.source,
                frame_id=frame.frame_id)


def crop_frame(frame: RGBD, rows: slice, cols: slice) -> RGBD:
    """The part (rows, cols) of ``frame``, its principal point moved with it (the points in C stay)."""
    k = frame.intrinsics
    r0, c0 = rows.start or 0, cols.start or 0
    depth = frame.depth_m[rows, cols]
    intrinsics = Intrinsics(width_px=depth.shape[1], height_px=depth.shape[0], fx_px=k.fx_px, fy_px=k.fy_px,
                            cx_px=k.cx_px - c0, cy_px=k.cy_px - r0)
    return RGBD(color_rgb=frame.color_rgb[rows, cols], depth_m=depth, intrinsics=intrinsics,
                T_base_cam=frame.T_base_cam, stamp_s=frame.stamp_s, camera=frame.camera, source=frame.source, frame_id=frame.frame_id)


def full_size_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A working-resolution mask at the frame's (H, W): bilinear then halved, so edges stay smooth
    and two masks that do not overlap still do not."""
    if mask.shape == tuple(shape):
        return mask
    up = cv2.resize(mask.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return up > 0.5


def weighted_lab(color_rgb: np.ndarray, lightness_weight: float) -> np.ndarray:
    """CIE Lab (L* 0..100, a*, b*) with L* scaled by ``lightness_weight``, float32 (H, W, 3)."""
    lab = cv2.cvtColor(color_rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    lab[..., 0] *= lightness_weight
    return lab


def colour_gradient(lab: np.ndarray, sigma_px: float) -> np.ndarray:
    """Largest colour difference across each pixel (2 px apart, rows and columns), float32 (H, W)."""
    smooth = cv2.GaussianBlur(lab, (0, 0), sigma_px)
    g = np.zeros(lab.shape[:2], np.float32)
    dx = smooth[:, 2:] - smooth[:, :-2]
    dy = smooth[2:] - smooth[:-2]
    g[:, 1:-1] = np.sqrt(np.einsum("ijk,ijk->ij", dx, dx))
    g[1:-1] = np.maximum(g[1:-1], np.sqrt(np.einsum("ijk,ijk->ij", dy, dy)))
    return g


class ModelFreeSegmenter(Segmenter):
    """Instance segmentation from RGB-D by geometry and colour; see the module docstring."""

    name = "model_free"
    classes = ShapeClassifier.classes

    def __init__(self, *, config: ModelFreeConfig = ModelFreeConfig(), classifier: ShapeClassifier | None = None):
        self.config = config
        self.classifier = classifier or ShapeClassifier()

    def segment(self, frame: RGBD) -> list[Instance]:
        """Every object instance of ``frame``, the support fitted to the whole image."""
        return self._segment(frame, None)

    def segment_at(self, frame: RGBD, pixel_uv: tuple[float, float]) -> list[Instance]:
        """The instances near the click ``pixel_uv`` (within the user-point radius), the support
        fitted under the clicked object; every mask at full size."""
        u, v = (float(c) for c in pixel_uv)
        if not (np.isfinite(u) and np.isfinite(v)):
            raise ValueError(f"pixel_uv must be finite, got {pixel_uv!r}")
        return self._segment(frame, (u, v))

    def _segment(self, frame: RGBD, pixel_uv: tuple[float, float] | None) -> list[Instance]:
        if frame.color_rgb.shape[:2] != frame.depth_m.shape:
            raise ValueError(f"colour {frame.color_rgb.shape[:2]} and depth {frame.depth_m.shape} sizes differ")
        work = working_frame(frame, self.config.working_width_px)
        scale = work.depth_m.shape[1] / frame.depth_m.shape[1]
        click = None if pixel_uv is None else ((pixel_uv[0] + 0.5) * scale - 0.5, (pixel_uv[1] + 0.5) * scale - 0.5)
        labelling = self.label(work, click_uv=click, near_radius_px=USER_POINT_RADIUS_PX * scale)
        rows, cols = labelling.window
        instances = []
        for k in range(1, int(labelling.labels.max()) + 1):
            mask = labelling.labels == k
            if not mask.any():
                continue
            name, confidence, scores = self.classifier.classify(mask, labelling.geometry)
            in_work = np.zeros(work.depth_m.shape, bool)
            in_work[rows, cols] = mask
            full = full_size_mask(in_work, frame.depth_m.shape)
            if full.any():
                instances.append(Instance.from_mask(full, name, confidence, scores))
        return instances

    def label(self, frame: RGBD, click_uv: tuple[float, float] | None = None,
              near_radius_px: float = USER_POINT_RADIUS_PX) -> Labelling:
        """The instance labels of one frame and the geometry they were computed on.

        Without ``click_uv``: the whole frame, the support fitted to all of it. Given it: the support
        is the plane under the clicked object, only the window holding what stands near the click
        (with some context) is segmented (``Labelling.window``), and only the instances within
        ``near_radius_px`` of the click are kept (and refined)."""
        if frame.color_rgb.shape[:2] != frame.depth_m.shape:
            raise ValueError(f"colour {frame.color_rgb.shape[:2]} and depth {frame.depth_m.shape} sizes differ")
        K = frame.intrinsics.matrix()
        if click_uv is None:
            return self._label(frame, analyze_depth(frame.depth_m, K, frame.T_base_cam), None, near_radius_px)
        quick = analyze_depth(frame.depth_m, K, frame.T_base_cam, click_uv=click_uv, edges=False)
        rows, cols = self._click_window(quick, frame.intrinsics, click_uv, near_radius_px)
        crop = crop_frame(frame, rows, cols)
        geo = analyze_depth(crop.depth_m, crop.intrinsics.matrix(), noise_coeff=quick.noise_coeff, plane=quick.plane)
        inside = self._label(crop, geo, (click_uv[0] - cols.start, click_uv[1] - rows.start), near_radius_px)
        return replace(inside, window=(rows, cols))

    def _click_window(self, quick: DepthGeometry, k: Intrinsics, click_uv: tuple[float, float],
                      near_radius_px: float) -> tuple[slice, slice]:
        """(rows, cols) of the part of the image a click's object can lie in: everything above the
        support connected to the pixels near the click, or, for a click on the support's level (a
        flat object), the largest object's size around the click; CLICK_CONTEXT_PX more each way."""
        h, w = quick.valid.shape
        u, v = click_uv
        n, comp = cv2.connectedComponents(quick.above.astype(np.uint8), connectivity=8)
        near = _labels_near(comp, click_uv, near_radius_px)
        r = near_radius_px
        u0, v0, u1, v1 = u - r, v - r, u + r + 1, v + r + 1
        if len(near):
            bu0, bv0, bu1, bv1 = bbox_of(np.isin(comp, near))
            u0, v0, u1, v1 = min(u0, bu0), min(v0, bv0), max(u1, bu1), max(v1, bv1)
        ui, vi = int(np.clip(round(u), 0, w - 1)), int(np.clip(round(v), 0, h - 1))
        z = quick.depth_m[max(vi - 4, 0):vi + 5, max(ui - 4, 0):ui + 5]
        if not (quick.above[vi, ui] and len(near)):
            # Nothing stands at the click: a flat object as large as any may lie there.
            z_click = float(np.median(z[z > 0])) if (z > 0).any() else float(np.median(quick.depth_m[quick.valid])) \
                if quick.valid.any() else 1.0
            half = self.config.max_object_extent_m * max(k.fx_px, k.fy_px) / max(z_click, 1e-3)
            u0, v0, u1, v1 = min(u0, u - half), min(v0, v - half), max(u1, u + half + 1), max(v1, v + half + 1)
        m = CLICK_CONTEXT_PX
        return (slice(max(int(np.floor(v0)) - m, 0), min(int(np.ceil(v1)) + m, h)),
                slice(max(int(np.floor(u0)) - m, 0), min(int(np.ceil(u1)) + m, w)))

    def _label(self, frame: RGBD, geo: DepthGeometry, click_uv: tuple[float, float] | None,
               near_radius_px: float) -> Labelling:
        cfg = self.config
        k = frame.intrinsics
        lab = weighted_lab(frame.color_rgb, cfg.lightness_weight)
        gradient = colour_gradient(lab, cfg.colour_smooth_sigma_px)
        geometric = geo.jump | geo.concave
        band = np.ones((3, 3), np.uint8)
        colour_cut = cv2.dilate((geo.jump | (gradient > cfg.colour_edge_de)).astype(np.uint8), band).astype(bool)
        cut = colour_cut | cv2.dilate(geo.concave.astype(np.uint8), band).astype(bool)   # = dilate(geometric | colour)

        # Area per pixel at its depth (holes take the median depth): sizes in m^2 whatever the distance.
        z = np.where(geo.valid, geo.depth_m, np.median(geo.depth_m[geo.valid]) if geo.valid.any() else 1.0)
        pixel_area = (z / k.fx_px) * (z / k.fy_px)

        seeds = self._pieces(geo.above & ~cut, pixel_area, first_label=_SEED_BACKGROUND + 1)
        if geo.plane is not None:
            de = self._distance_to_support_colour(lab, geo, k.fx_px)
            # A raised part that the cuts left without any seed (a toothbrush's 8 mm handle, its
            # narrow top cut along by noise creases into pieces under min_piece_area_m2) is seeded
            # by its colour like a flat object, cut there only where colour or depth jumps: where
            # depth gave a seed, nothing changes, so touching objects still part at their creases.
            _, raised = cv2.connectedComponents(geo.above.astype(np.uint8), connectivity=8)
            seeded = np.unique(raised[seeds > _SEED_BACKGROUND])
            unseeded = geo.above & ~np.isin(raised, seeded[seeded > 0])
            flat = (de > cfg.flat_object_de) & (((geo.support | ~geo.valid) & ~cut) | (unseeded & ~colour_cut))
            flat = cv2.morphologyEx(flat.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
            first = max(int(seeds.max()), _SEED_BACKGROUND) + 1
            flat_seeds = self._pieces(flat & (seeds == 0), pixel_area, first_label=first)
            seeds = np.where(flat_seeds > 0, flat_seeds, seeds)
            background = ((geo.support & (de <= cfg.support_seed_share * cfg.flat_object_de)) | geo.below) & ~cut
            seeds[background & (seeds == 0)] = _SEED_BACKGROUND
        if seeds.max() <= _SEED_BACKGROUND:
            return Labelling(np.zeros(frame.depth_m.shape, np.int32), geo)

        # Grow the seeds over what is left, along colour edges; only the unlabelled pixels (and
        # their labelled rim) take part, which keeps the watershed cheap.
        elevation = gradient + np.float32(cfg.geometric_edge_elevation) * (geometric.astype(np.float32) + geo.jump)
        todo = cv2.dilate((seeds == 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        grown = np.where(todo, watershed(elevation, seeds, mask=todo), seeds).astype(np.int32)
        grown[grown == 0] = _SEED_BACKGROUND            # cut off from every seed: nothing known there

        merged = merge_pieces(grown, lab, frame.color_rgb, geo.depth_m, geometric, geo.jump,
                              background=_SEED_BACKGROUND, rules=cfg.merge)
        pieces = self._instances(merged, pixel_area, background=_SEED_BACKGROUND)
        # At a click only the pieces near it can be chosen: the others need no checking.
        candidates = (np.arange(1, int(pieces.max()) + 1) if click_uv is None
                      else _labels_near(pieces, click_uv, near_radius_px))
        kept = np.setdiff1d(candidates, self._structures(pieces, geo, k.matrix(), candidates))
        labels = np.where(np.isin(pieces, kept), pieces, BACKGROUND).astype(np.int32)
        if cfg.grabcut_iterations > 0:
            # Structures taken out stay out: GrabCut keeps them as background like other instances.
            labels = self._refine(frame.color_rgb, labels, keep_out=pieces > 0)
        return Labelling(self._instances(labels, pixel_area, background=BACKGROUND), geo)

    def _structures(self, pieces: np.ndarray, geo: DepthGeometry, K: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The labels among ``candidates`` of ``pieces`` (0 background) that are no object: larger
        than any graspable object, rising from below the support, or not over the support (see
        ModelFreeConfig)."""
        cfg = self.config
        n = int(pieces.max()) + 1
        if n <= 1 or len(candidates) == 0:
            return np.zeros(0, np.int32)
        smooth_below, perimeter = _boundary_into_below(pieces, geo, n)
        out = []
        for k in candidates:
            mask = pieces == k
            if not mask.any():
                continue
            if perimeter[k] and smooth_below[k] > cfg.rising_share * perimeter[k]:
                out.append(k)                              # rises from below the support
            elif _extent_m(geo, mask) > cfg.max_object_extent_m:
                out.append(k)                              # larger than any graspable object
            elif _beyond_share(geo, mask, K, cfg.footprint_points) > cfg.max_beyond_share:
                out.append(k)                              # not over the support: beside or past it
        return np.asarray(out, np.int32)

    def _refine(self, color_rgb: np.ndarray, labels: np.ndarray, keep_out: np.ndarray | None = None) -> np.ndarray:
        """Each instance's rim re-decided by GrabCut in a window around it (background 0 in, 0 out);
        pixels of other instances and of ``keep_out`` stay out of it."""
        cfg = self.config
        h, w = labels.shape
        bgr = np.ascontiguousarray(color_rgb[..., ::-1])
        rim = np.ones((2 * cfg.grabcut_rim_px + 1,) * 2, np.uint8)
        out = labels.copy()
        for k in range(1, int(labels.max()) + 1):
            mask = labels == k
            if not mask.any():
                continue
            u0, v0, u1, v1 = bbox_of(mask)
            m = cfg.grabcut_margin_px
            u0, v0, u1, v1 = max(u0 - m, 0), max(v0 - m, 0), min(u1 + m, w), min(v1 + m, h)
            obj = mask[v0:v1, u0:u1].astype(np.uint8)
            core = cv2.erode(obj, rim).astype(bool)
            if not core.any():
                continue                                  # too thin to have a sure core: keep it as it is
            state = np.full(obj.shape, cv2.GC_BGD, np.uint8)
            state[cv2.dilate(obj, rim).astype(bool)] = cv2.GC_PR_BGD
            state[obj.astype(bool)] = cv2.GC_PR_FGD
            state[core] = cv2.GC_FGD
            others = (labels[v0:v1, u0:u1] > 0) & ~obj.astype(bool)
            if keep_out is not None:
                others |= keep_out[v0:v1, u0:u1] & ~obj.astype(bool)
            state[others] = cv2.GC_BGD                    # other objects stay theirs
            bg_model, fg_model = np.zeros((1, 65)), np.zeros((1, 65))
            cv2.setRNGSeed(GRABCUT_RNG_SEED)
            cv2.grabCut(bgr[v0:v1, u0:u1], state, None, bg_model, fg_model, cfg.grabcut_iterations,
                        cv2.GC_INIT_WITH_MASK)
            grown = (state == cv2.GC_FGD) | (state == cv2.GC_PR_FGD)
            window = out[v0:v1, u0:u1]
            window[(window == k) & ~grown] = 0
            window[grown & (window == 0)] = k
        return out

    def _pieces(self, mask: np.ndarray, pixel_area: np.ndarray, first_label: int) -> np.ndarray:
        """Connected pieces (4-connected: diagonal leaks through a cut are closed) of at least the
        seed area, numbered from ``first_label``; 0 elsewhere."""
        n, comp = cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)
        area = ndi.sum_labels(pixel_area, comp, np.arange(n))
        keep = area >= self.config.min_piece_area_m2
        keep[0] = False
        renumber = np.zeros(n, np.int32)
        renumber[keep] = np.arange(first_label, first_label + np.count_nonzero(keep))
        return renumber[comp]

    def _distance_to_support_colour(self, lab: np.ndarray, geo: DepthGeometry, fx_px: float) -> np.ndarray:
        """Weighted Lab distance of every pixel to the support's local colour."""
        cfg = self.config
        h, w = geo.valid.shape
        s = cfg.support_colour_scale
        size = (max(w // s, 1), max(h // s, 1))
        margin = np.ones((2 * cfg.object_margin_px + 1,) * 2, np.uint8)
        clear = geo.support & ~cv2.dilate(geo.above.astype(np.uint8), margin).astype(bool)
        small = cv2.resize(lab, size, interpolation=cv2.INTER_AREA)
        clear_small = cv2.resize(clear.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        if not clear_small.any():
            clear_small = cv2.resize(geo.support.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        if not clear_small.any():
            return np.zeros((h, w), np.float32)
        typical = np.median(small[clear_small], axis=0)
        z_support = float(np.median(geo.depth_m[geo.support]))
        filled = np.where(clear_small[..., None], small, typical)
        # medianBlur takes 8-bit images for large windows: shift a*, b* into 0..255 (1-unit steps).
        offset = np.array([0.0, 128.0, 128.0], np.float32)
        window_px = cfg.support_colour_window_m * fx_px / z_support / s
        window = int(np.clip(window_px, 3, max(size))) | 1
        local = cv2.medianBlur(np.clip(filled + offset, 0, 255).astype(np.uint8), window).astype(np.float32) - offset
        local = cv2.resize(local, (w, h), interpolation=cv2.INTER_LINEAR)
        diff = lab - local
        return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))

    def _instances(self, labels: np.ndarray, pixel_area: np.ndarray, background: int) -> np.ndarray:
        """Background 0, instances 1..n ordered by area (largest first), tiny leftovers dropped."""
        n = int(labels.max()) + 1
        area = np.bincount(labels.ravel(), pixel_area.ravel(), minlength=n)
        area[background] = 0
        area[0] = 0
        order = [i for i in np.argsort(-area, kind="stable") if area[i] >= self.config.min_instance_area_m2]
        renumber = np.zeros(n, np.int32)
        renumber[order] = np.arange(1, len(order) + 1)
        return renumber[labels]


def _labels_near(labels: np.ndarray, click_uv: tuple[float, float], radius_px: float) -> np.ndarray:
    """The labels (> 0) with a pixel within ``radius_px`` of the click (the user-point radius)."""
    h, w = labels.shape
    u, v = click_uv
    r = int(np.ceil(radius_px))
    u0, u1 = max(int(np.floor(u)) - r, 0), min(int(np.ceil(u)) + r + 1, w)
    v0, v1 = max(int(np.floor(v)) - r, 0), min(int(np.ceil(v)) + r + 1, h)
    if u0 >= u1 or v0 >= v1:
        return np.zeros(0, labels.dtype)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    disk = (uu - u) ** 2 + (vv - v) ** 2 <= radius_px ** 2
    found = np.unique(labels[v0:v1, u0:u1][disk])
    return found[found > 0]


def _boundary_into_below(pieces: np.ndarray, geo: DepthGeometry, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per label: neighbour pairs (4-neighbours) from the piece into a pixel clearly below the
    support with no depth jump between (the surface runs on downwards), and all boundary pairs."""
    z = geo.depth_m
    thr = jump_threshold_m(z, geo.noise_coeff)
    smooth = np.zeros(n, np.int64)
    perimeter = np.zeros(n, np.int64)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        la, lb = pieces[a], pieces[b]
        differ = la != lb
        continuous = geo.valid[a] & geo.valid[b] & (np.abs(z[a] - z[b]) <= np.minimum(thr[a], thr[b]))
        for inside, outside, below_out in ((la, lb, geo.below[b]), (lb, la, geo.below[a])):
            edge = differ & (inside > 0)
            perimeter += np.bincount(inside[edge], minlength=n)
            run_on = edge & (outside == 0) & below_out & continuous
            smooth += np.bincount(inside[run_on], minlength=n)
    return smooth, perimeter


def _extent_m(geo: DepthGeometry, mask: np.ndarray) -> float:
    """The piece's largest size (m): along the support (its footprint's longer side) or its height
    above it; without a plane, along its principal axes. Robust to a few flying pixels (2-98 %)."""
    pts = geo.points_cam[mask & geo.valid]
    if len(pts) < 10:
        return 0.0
    pts = pts[:: max(len(pts) // 5000, 1)].astype(np.float64)      # 5000 points give the percentiles
    if geo.plane is not None:
        n = geo.plane.normal
        height = float(np.percentile(pts @ n + geo.plane.offset_m, 98))
        flat = pts - np.outer(pts @ n, n)
        centred = flat - flat.mean(axis=0)
    else:
        height = 0.0
        centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    along = centred @ vt.T
    spans = np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)
    return float(max(height, spans.max()))


def _beyond_share(geo: DepthGeometry, mask: np.ndarray, K: np.ndarray, max_points: int) -> float:
    """Share of the piece's footprint (its points dropped onto the support plane, projected back into
    the image) where the image shows a surface beneath the plane: no support under that part. The
    footprint is hidden (by the piece itself) or seen as support where the piece stands on it."""
    if geo.plane is None:
        return 0.0
    pts = geo.points_cam[mask & geo.valid]
    if len(pts) == 0:
        return 0.0
    pts = pts[:: max(len(pts) // max_points, 1)].astype(np.float64)
    n = geo.plane.normal
    foot = pts - np.outer(geo.plane.height_m(pts), n)
    ahead = foot[:, 2] > 1e-3                      # in front of the camera
    foot = foot[ahead]
    if len(foot) == 0:
        return 0.0
    h, w = mask.shape
    u = np.round(K[0, 0] * foot[:, 0] / foot[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * foot[:, 1] / foot[:, 2] + K[1, 2]).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v = u[inside], v[inside]
    seen = geo.valid[v, u]
    if not seen.any():
        return 0.0
    return float(np.count_nonzero(geo.below[v, u] & seen)) / float(np.count_nonzero(seen))
