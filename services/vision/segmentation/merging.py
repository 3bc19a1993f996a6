"""Merging over-segmented pieces into objects: which neighbouring pieces belong to one object.

The pieces come from cutting the image at depth jumps, concave creases and colour edges, so one
object is often several pieces (a cup's outside, inside and handle; a box's faces; a label).
Two neighbouring pieces are one object when any rule below holds for the boundary between them:

1. *Shading*: the boundary is mostly a colour edge with no geometric cut under it and the hue
   is alike: one smooth surface whose lightness changes (shading across a box's convex edge).
2. *Enclosed*: one piece is enclosed by the other (almost all its boundary is shared) and lies
   behind it (a cup's inside seen over its rim), or has the same chroma (a bottle's neck from
   above), or meets it without a geometric cut (a label, a print inside the outline).
3. *Same colour* with evidence they are attached: the boundary is mostly a concave crease rather
   than an occlusion jump (a handle), or the farther piece is mostly bounded by the nearer one (the
   far wall of a glass seen over its near rim), or their union is as convex as the more convex of
   the two (a wall split by a crease line).
4. *Behind, same chroma*: the farther piece is mostly bounded by the nearer one and only lightness
   differs (shading of one material).

Two touching objects of the same colour whose boundary is a concave crease (a black phone against
a black remote) satisfy rule 3 too: without a learned model they cannot be told from a handle.

Merging runs in rounds; each round recomputes the statistics on the merged pieces, so a piece
enclosed by two pieces of one object is recognised once those two are one.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Merging stops after this many rounds (each merges every piece at most once; 3-4 rounds are typical).
MAX_ROUNDS = 20


@dataclass(frozen=True)
class MergeRules:
    """The thresholds of the rules above."""

    texture_max_geometric_share: float = 0.35
    """Rules 1 and 2: at most this share of the shared boundary lies on a jump or crease (the rest is
    a colour edge only). A third leaves room for noise-born crease pixels along a texture edge."""
    shading_max_angle_deg: float = 15.0
    """Rule 1: ... and the mean RGB vectors lie within this angle: shading scales a colour's RGB
    vector, it does not turn it (dark red to bright red turns it about 12 deg through the ambient
    light; red to blue turns it 70 deg). Two flush objects of different hues stay apart; a print of
    other hues that reaches an object's outline splits it (one inside the outline is joined by rule 2)."""
    enclosed_share: float = 0.8
    """Rule 2: share of a piece's boundary that the enclosing piece holds (the rest: holes, noise)."""
    behind_share: float = 0.5
    """Rules 3 and 4: share of the farther piece's boundary that the nearer piece holds."""
    same_colour_de: float = 10.0
    """Rule 3: distance of the mean colours (CIE Lab, lightness weighted) of one material."""
    same_chroma: float = 8.0
    """Rules 2 and 4: distance of the mean chroma (a*, b*) of one material under different shading."""
    attached_max_jump_share: float = 0.5
    """Rule 3: a boundary with less than half on depth jumps is a crease: the pieces touch in 3-D."""
    convex_union_slack: float = 0.03
    """Rule 3: the union's solidity may fall this far below the more solid piece's ..."""
    convex_union_max_jump_share: float = 0.9
    """... unless nearly all the boundary is a jump: one piece stands in front of the other along all
    of it, as a box beside a taller one (a wall split by a crease line has creases along it too)."""
    min_shared_share: float = 0.02
    """Any rule: the shared boundary is at least this share of the shorter perimeter (a corner
    contact of a few pixels says nothing)."""


@dataclass(frozen=True)
class _Stats:
    n: int
    count: np.ndarray        # pixels per label
    colour: np.ndarray       # (n, 3) mean weighted Lab
    rgb: np.ndarray          # (n, 3) mean RGB
    depth_m: np.ndarray      # mean valid depth
    perimeter: np.ndarray    # neighbour pairs with any other label
    pair_code: np.ndarray    # lo * n + hi of each adjacent pair
    shared: np.ndarray       # boundary pairs between them
    geometric: np.ndarray    # ... of which on a jump or crease
    jumps: np.ndarray        # ... of which on a jump


def _stats(labels: np.ndarray, lab: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, geometric: np.ndarray,
           jump: np.ndarray) -> _Stats:
    n = int(labels.max()) + 1
    flat = labels.ravel()
    count = np.bincount(flat, minlength=n)
    colour = np.stack([np.bincount(flat, lab[..., c].ravel(), minlength=n) for c in range(3)], 1)
    colour /= np.maximum(count, 1)[:, None]
    mean_rgb = np.stack([np.bincount(flat, rgb[..., c].ravel().astype(np.float64), minlength=n) for c in range(3)], 1)
    mean_rgb /= np.maximum(count, 1)[:, None]
    valid = depth_m > 0
    depth = np.bincount(labels[valid], depth_m[valid], minlength=n) / np.maximum(
        np.bincount(labels[valid], minlength=n), 1)
    a_parts, b_parts, g_parts, j_parts = [], [], [], []
    pairs = ((labels[:, :-1], labels[:, 1:], geometric[:, :-1] | geometric[:, 1:], jump[:, :-1] | jump[:, 1:]),
             (labels[:-1], labels[1:], geometric[:-1] | geometric[1:], jump[:-1] | jump[1:]))
    for a, b, g, j in pairs:
        differ = a != b
        a_parts.append(a[differ])
        b_parts.append(b[differ])
        g_parts.append(g[differ])
        j_parts.append(j[differ])
    a, b = np.concatenate(a_parts), np.concatenate(b_parts)
    g, j = np.concatenate(g_parts), np.concatenate(j_parts)
    perimeter = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    code = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
    pair_code, inverse, shared = np.unique(code, return_inverse=True, return_counts=True)
    return _Stats(n, count, colour, mean_rgb, depth, perimeter, pair_code, shared,
                  np.bincount(inverse, g, minlength=len(pair_code)), np.bincount(inverse, j, minlength=len(pair_code)))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two RGB vectors; 0 when either is black (no hue to compare)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-6 or nb < 1e-6:
        return 0.0
    return float(np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0))))


def solidity(mask: np.ndarray) -> float:
    """Area over convex-hull area (the hull's half-pixel rim counted, so a filled convex blob gives ~1)."""
    points = cv2.findNonZero(mask.astype(np.uint8))
    hull = cv2.convexHull(points)
    return float(np.count_nonzero(mask)) / max(cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True), 1.0)


def merge_pieces(labels: np.ndarray, lab: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, geometric: np.ndarray,
                 jump: np.ndarray, background: int, rules: MergeRules = MergeRules()) -> np.ndarray:
    """Labels with the pieces that belong together merged (the background label is never merged).

    ``lab`` is the (H, W, 3) weighted Lab image, ``rgb`` the colour image, ``geometric`` the
    jump-or-crease mask, ``jump`` the jump mask; label values are kept (a merged piece takes one of
    its pieces' labels).
    """
    labels = labels.copy()
    for _ in range(MAX_ROUNDS):
        s = _stats(labels, lab, rgb, depth_m, geometric, jump)
        root = np.arange(s.n)
        merged: set[int] = set()
        for i in np.argsort(-s.shared, kind="stable"):
            x, y = divmod(int(s.pair_code[i]), s.n)
            if background in (x, y) or x in merged or y in merged:
                continue
            if _belong_together(labels, s, i, x, y, rules):
                root[y] = x
                merged |= {x, y}
        if not merged:
            break
        labels = root[labels]
    return labels


def _belong_together(labels: np.ndarray, s: _Stats, i: int, x: int, y: int, rules: MergeRules) -> bool:
    shared = float(s.shared[i])
    if shared < rules.min_shared_share * min(s.perimeter[x], s.perimeter[y]):
        return False
    smooth = s.geometric[i] / shared < rules.texture_max_geometric_share
    de = float(np.linalg.norm(s.colour[x] - s.colour[y]))
    d_chroma = float(np.linalg.norm(s.colour[x, 1:] - s.colour[y, 1:]))
    if smooth and _angle_deg(s.rgb[x], s.rgb[y]) < rules.shading_max_angle_deg:
        return True                                                        # rule 1
    inner, outer = (x, y) if shared / max(s.perimeter[x], 1) >= shared / max(s.perimeter[y], 1) else (y, x)
    if shared / max(s.perimeter[inner], 1) > rules.enclosed_share and (
            smooth or s.depth_m[inner] > s.depth_m[outer] or d_chroma < rules.same_chroma):
        return True                                                        # rule 2
    far = x if s.depth_m[x] > s.depth_m[y] else y
    behind = shared / max(s.perimeter[far], 1) > rules.behind_share
    if behind and d_chroma < rules.same_chroma:
        return True                                                        # rule 4
    if de < rules.same_colour_de:
        if s.jumps[i] / shared < rules.attached_max_jump_share or behind:
            return True                                                    # rule 3
        if s.jumps[i] / shared > rules.convex_union_max_jump_share:
            return False                   # one occludes the other all along: two objects, however convex
        mx, my = labels == x, labels == y
        return solidity(mx | my) >= max(solidity(mx), solidity(my)) - rules.convex_union_slack
    return False
