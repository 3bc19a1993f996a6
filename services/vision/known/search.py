"""Which segmented instance is the known object? (sec. 4.3: "crop the scene depth image to the object region").

The dissertation's flow recognizes the object first and crops to its region. Here the user names the
object (``hitl pick --object NAME``) and may point at it:

* with a pixel: the instance the user pointed at (the selection rule of sec. 4.2) is the crop;
* without one: a learned segmenter may already name the object (instances of the object's
  ``class_name``); else every instance is a candidate, and so is every pair of touching instances
  joined (a segmentation may cut one object in two). Candidates whose 3-D extent cannot be the
  object's (larger than :data:`MAX_EXTENT_REL` of the model's diameter, or smaller than
  :data:`MIN_EXTENT_REL` of it) are dropped; the rest are ranked by how well the best PPF pose in
  the first frame explains them (:meth:`KnownObjectLocator.frame_result`) times the share of the
  posed model's visible surface that falls on their mask (:meth:`KnownObjectLocator.mask_coverage`),
  and the burst is located on them in that order until a pose is accepted, at most
  :data:`MAX_CANDIDATES` of them. (Locating all of them and keeping the best-explained accepted
  pose did worse, 16 against 17 of 18 in ``make bench-vision_known``: a look-alike, a cup for a
  mug, explains its crop as well, and the first-frame rank is the better guide.)

A pose is accepted when the locator accepts it and the coverage is at least
:attr:`AcceptLimits.min_mask_coverage`: the locator's fitness only asks whether the crop lies on the model, not
whether the model is all there.

The burst's camera is held still, so the first frame's mask crops every frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import ndimage

from services.core.frames import RGBD
from services.vision.known.model import KnownObjectError
from services.vision.known.pose import DEFAULT_ACCEPT, KnownObjectLocator, LocateResult
from services.vision.segmentation import Instance, bbox_of
from services.vision.selection import USER_POINT_RADIUS_PX, select_at_pixel

#: A candidate's extent (the diagonal of the 5th-95th percentile box of its points, which ignores
#: the mixed pixels at its edge) may exceed the model's diameter by this factor: depth noise and a
#: sliver of the support in the mask [choice].
MAX_EXTENT_REL = 1.3
#: ... and be this small against it: an object half hidden by another still counts [choice].
MIN_EXTENT_REL = 0.25
#: Pixels the mask is grown by before the coverage test (mask edges, model-to-sensor offsets) [choice].
MASK_GROWTH_PX = 3
#: Masks this close (pixels) touch: their union is a candidate too [choice: the mixed-pixel band at
#: an object's edge, where a segmentation's cut runs].
TOUCH_PX = 2
#: Candidates located over the whole burst before giving up on an accepted pose: each costs about
#: 0.3-0.6 s on one core [choice].
MAX_CANDIDATES = 3


@dataclass(frozen=True)
class Search:
    """The outcome: the located pose and the instance it was found on, or why there is none.
    ``accepted`` is the locator's verdict and the coverage test together; ``reason`` says why not."""

    result: LocateResult | None
    instance: Instance | None
    reason: str = ""
    candidates: int = 0                   # instances that passed the size test
    coverage: float = 0.0                 # LocateResult pose's mask coverage (KnownObjectLocator.mask_coverage)
    min_coverage: float = DEFAULT_ACCEPT.min_mask_coverage   # the locator's AcceptLimits.min_mask_coverage

    @property
    def accepted(self) -> bool:
        return self.result is not None and self.result.accepted and self.coverage >= self.min_coverage


def extent_m(points: np.ndarray) -> float:
    """The robust size of a cloud: the diagonal of its 5th-95th percentile box."""
    if len(points) == 0:
        return 0.0
    lo, hi = np.percentile(points, [5, 95], axis=0)
    return float(np.linalg.norm(hi - lo))


def find_known_object(locator: KnownObjectLocator, frames: Sequence[RGBD], instances: Sequence[Instance], *,
                      class_name: str = "", pixel_uv: tuple[float, float] | None = None,
                      radius_px: float = USER_POINT_RADIUS_PX) -> Search:
    """Locate ``locator``'s object in the burst, on the instance of ``frames[0]`` chosen as above.
    A crop that cannot be matched is a result (``Search.reason``), not an error."""
    if not frames:
        raise KnownObjectError("locate needs at least one frame")
    if pixel_uv is not None:
        chosen = select_at_pixel(instances, pixel_uv, radius_px)
        if chosen is None:
            return Search(None, None, f"no object was segmented within {radius_px:g} px of the pixel "
                                      f"({pixel_uv[0]:g}, {pixel_uv[1]:g})")
        return _located(locator, frames, chosen, 1) or Search(
            None, chosen, f"the object at the pixel has too little depth to match {locator.name}", 1)

    named = [i for i in instances if class_name and i.class_name == class_name]
    pool = named or list(instances)
    pool += touching_pairs(pool)
    d = locator.diameter_m
    sized = [i for i in pool if MIN_EXTENT_REL * d <= extent_m(frames[0].points_cam(i.mask)) <= MAX_EXTENT_REL * d]
    if not sized:
        return Search(None, None, f"none of the {len(pool)} segmented object(s) is the size of {locator.name} "
                                  f"({d * 1e3:.0f} mm across)")
    ranked = []
    for inst in sized:
        try:
            hypothesis = locator.frame_result(0, frames[0], locator.crop(frames[0], mask=inst.mask))
        except KnownObjectError:                  # too few depth points to match
            continue
        if hypothesis is not None:
            coverage = locator.mask_coverage(frames[0], hypothesis.T_cam_obj, _grown(inst.mask))
            ranked.append((hypothesis.score * coverage, inst))
    ranked.sort(key=lambda pair: -pair[0])
    best = None
    for _, inst in ranked[:MAX_CANDIDATES]:
        search = _located(locator, frames, inst, len(sized))
        if search is None:
            continue
        if search.accepted:
            return search
        if best is None or _quality(search) > _quality(best):
            best = search
    return best or Search(None, None, f"no segmented object of {locator.name}'s size could be matched", len(sized))


def touching_pairs(instances: Sequence[Instance]) -> list[Instance]:
    """Each pair of instances whose masks touch (within TOUCH_PX), joined: a segmentation that cut one
    object in two (a cup at its rim, a bottle at its label) still offers the whole as a candidate."""
    grown = [ndimage.binary_dilation(i.mask, iterations=TOUCH_PX) for i in instances]
    pairs = []
    for a in range(len(instances)):
        for b in range(a + 1, len(instances)):
            if (grown[a] & instances[b].mask).any():
                mask = instances[a].mask | instances[b].mask
                pairs.append(Instance(mask=mask, class_name=f"{instances[a].class_name}+{instances[b].class_name}",
                                      confidence=min(instances[a].confidence, instances[b].confidence),
                                      bbox_px=bbox_of(mask)))
    return pairs


def _located(locator: KnownObjectLocator, frames: Sequence[RGBD], inst: Instance, candidates: int) -> Search | None:
    """The burst located on ``inst``'s mask, with the coverage test; None if the crop cannot be matched."""
    try:
        result = locator.locate(frames, mask=inst.mask)
    except KnownObjectError:
        return None
    coverage = locator.mask_coverage(frames[0], result.T_cam_obj, _grown(inst.mask))
    reasons = [result.reason] if result.reason else []
    least = locator.accept.min_mask_coverage
    if coverage < least:
        reasons.append(f"only {coverage:.0%} of the model's visible surface falls on the object's mask "
                       f"(< {least:.0%}): it is not this object, or not all of it is seen")
    return Search(result, inst, "; ".join(reasons), candidates, coverage, least)


def _quality(search: Search) -> float:
    return search.result.fitness * (1 - search.result.see_through) * search.coverage


def _grown(mask: np.ndarray) -> np.ndarray:
    """The mask grown by MASK_GROWTH_PX: a posed model's rim may fall just outside a tight mask."""
    return ndimage.binary_dilation(mask, iterations=MASK_GROWTH_PX)
