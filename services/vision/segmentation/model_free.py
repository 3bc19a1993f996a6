"""The default segmentation backend: instance masks from RGB-D without learned weights.

1. Geometry (``geometry.py``): the depth noise, the support plane, depth jumps, concave creases.
2. Pieces: the pixels above the support, cut at jumps, creases and colour edges, fall apart into
   connected pieces; each piece of at least ``min_piece_area_m2`` is a seed. Touching objects come
   apart here: where two objects touch, their surfaces meet at a jump or a concave crease.
3. Flat objects that depth cannot separate from the support (a phone or a spoon lying flat): pixels
   whose colour differs from the support's local colour (a median over a large window, objects
   left out) are seeds too.
4. Growing back: a watershed over the colour gradient (jumps and creases raised) grows the seeds
   and the support over the cut bands and the depth holes, so mask boundaries follow colour edges.
5. Merging (``merging.py``): neighbouring pieces of one object join (a cup's inside, a handle,
   a label); pieces too small to be an object are dropped.
6. Refining (GrabCut, OpenCV): each mask's rim is re-decided by colour models of the object and its
   surroundings, the mask's core kept as object and the other instances kept out.
7. Naming (``shape_classes.py``): a shape class and a confidence per instance.

Measured on simulated clutter (``bench/vision.py``): mean IoU of clicked objects about 0.95 where
objects touch (GrabCut adds about 0.01 on the simulated D435 and 0.03 with three times its depth
noise); the issue's reference on a real frame was 0.3 for plane fit + clustering and 0.75-0.8 for
cuts + colour watershed + GrabCut.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import cv2
import numpy as np
from scipy import ndimage as ndi
from skimage.segmentation import watershed

from services.core.frames import RGBD
from services.vision.segmentation.base import Instance, Segmenter, bbox_of
from services.vision.segmentation.geometry import DepthGeometry, analyze_depth
from services.vision.segmentation.merging import MergeRules, merge_pieces
from services.vision.segmentation.shape_classes import ShapeClassifier

BACKGROUND = 0      # label of the support and everything that is not an object, in the returned labels
_SEED_BACKGROUND = 1  # the same during the watershed, where 0 means "not yet labelled"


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
    merge: MergeRules = field(default_factory=MergeRules)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "merge" and not value >= 0:  # grabcut_iterations may be 0: no refinement
                raise ValueError(f"{f.name} must be >= 0, got {value}")
        for name in ("colour_smooth_sigma_px", "support_colour_window_m", "support_colour_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Labelling:
    """The per-pixel result: ``labels`` (H, W) int32, 0 = background, k > 0 one label per instance."""

    labels: np.ndarray
    geometry: DepthGeometry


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
        labelling = self.label(frame)
        instances = []
        for k in range(1, int(labelling.labels.max()) + 1):
            mask = labelling.labels == k
            if not mask.any():
                continue
            name, confidence, scores = self.classifier.classify(mask, labelling.geometry)
            instances.append(Instance.from_mask(mask, name, confidence, scores))
        return instances

    def label(self, frame: RGBD) -> Labelling:
        """The instance label image of one frame (and the geometry it was computed on)."""
        cfg = self.config
        k = frame.intrinsics
        if frame.color_rgb.shape[:2] != frame.depth_m.shape:
            raise ValueError(f"colour {frame.color_rgb.shape[:2]} and depth {frame.depth_m.shape} sizes differ")
        geo = analyze_depth(frame.depth_m, k.matrix(), frame.T_base_cam)
        lab = weighted_lab(frame.color_rgb, cfg.lightness_weight)
        gradient = colour_gradient(lab, cfg.colour_smooth_sigma_px)
        geometric = geo.jump | geo.concave
        cut = cv2.dilate((geometric | (gradient > cfg.colour_edge_de)).astype(np.uint8),
                         np.ones((3, 3), np.uint8)).astype(bool)

        # Area per pixel at its depth (holes take the median depth): sizes in m^2 whatever the distance.
        z = np.where(geo.valid, geo.depth_m, np.median(geo.depth_m[geo.valid]) if geo.valid.any() else 1.0)
        pixel_area = (z / k.fx_px) * (z / k.fy_px)

        seeds = self._pieces(geo.above & ~cut, pixel_area, first_label=_SEED_BACKGROUND + 1)
        if geo.plane is not None:
            de = self._distance_to_support_colour(lab, geo, k.fx_px)
            flat = (de > cfg.flat_object_de) & (geo.support | ~geo.valid) & ~cut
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
        labels = self._instances(merged, pixel_area, background=_SEED_BACKGROUND)
        if cfg.grabcut_iterations > 0:
            labels = self._instances(self._refine(frame.color_rgb, labels), pixel_area, background=BACKGROUND)
        return Labelling(labels, geo)

    def _refine(self, color_rgb: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Each instance's rim re-decided by GrabCut in a window around it (background 0 in, 0 out)."""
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
            state[others] = cv2.GC_BGD                    # other objects stay theirs
            bg_model, fg_model = np.zeros((1, 65)), np.zeros((1, 65))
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
