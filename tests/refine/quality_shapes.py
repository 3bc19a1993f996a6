"""Silhouettes for the quality-measure tests: binary uint8 masks (0/1), x = column, y = row."""
from __future__ import annotations

import math

import cv2
import numpy as np

HEIGHT, WIDTH = 240, 320
CENTRE = (160, 120)  # (x, y)


def blank(height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    return np.zeros((height, width), np.uint8)


def polygon(points, height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """Filled polygon through (x, y) vertices given in pixels (sub-pixel vertices allowed)."""
    mask = blank(height, width)
    shift = 8
    cv2.fillPoly(mask, [np.rint(np.asarray(points) * (1 << shift)).astype(np.int32)], 1, cv2.LINE_8, shift)
    return mask


def rectangle(half_width: float, half_height: float, centre=CENTRE, angle_rad: float = 0.0) -> np.ndarray:
    """A rectangle whose 'width' axis points along angle_rad (from image +x towards +y)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    corners = [(sx * half_width, sy * half_height) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return polygon([(centre[0] + u * c - v * s, centre[1] + u * s + v * c) for u, v in corners])


def trapezoid(top_half_width: float, edge_angle_rad: float, height: float, centre=CENTRE) -> np.ndarray:
    """Symmetric trapezoid, wider at the bottom: both sides lean out by edge_angle_rad from vertical."""
    x, y = centre
    top, bottom = y - height / 2, y + height / 2
    spread = top_half_width + height * math.tan(edge_angle_rad)
    return polygon([(x - top_half_width, top), (x + top_half_width, top), (x + spread, bottom), (x - spread, bottom)])


def parallelogram(half_width: float, edge_angle_rad: float, height: float, centre=CENTRE) -> np.ndarray:
    """Both sides lean the same way ('/'), by edge_angle_rad from vertical."""
    x, y = centre
    shift = height / 2 * math.tan(edge_angle_rad)
    top, bottom = y - height / 2, y + height / 2
    left, right = x - half_width, x + half_width
    return polygon([(left + shift, top), (right + shift, top), (right - shift, bottom), (left - shift, bottom)])


def disk(radius: int, centre=CENTRE) -> np.ndarray:
    mask = blank()
    cv2.circle(mask, centre, radius, 1, -1)
    return mask


def spoon(height: int = 300, width: int = 400) -> np.ndarray:
    """A long thin handle and an oval head (the kind of object in Fig. 3.7)."""
    mask = blank(height, width)
    cv2.line(mask, (80, 230), (260, 110), 1, 14)
    cv2.ellipse(mask, (295, 85), (45, 28), -34, 0, 360, 1, -1)
    return mask


def mug_from_top(height: int = 260, width: int = 300) -> np.ndarray:
    """A ring (the mug wall, the 'silhouette for grasping' of Fig. 3.5) with a handle."""
    mask = blank(height, width)
    cv2.circle(mask, (140, 130), 55, 1, 9)
    cv2.ellipse(mask, (205, 130), (28, 18), 0, -90, 90, 1, 7)
    return mask


def blobs(seed: int, height: int = 200, width: int = 260) -> np.ndarray:
    """Smoothed random noise, thresholded: ragged outlines, holes, specks and thin necks."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal((height, width)), (0, 0), 6)
    return (noise > 0.02).astype(np.uint8)
