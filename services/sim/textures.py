"""Procedural and scanned textures for the randomized scenes (``services/sim/randomized.py``).

Each function returns an (n, n, 3) uint8 RGB image drawn from ``rng``. The scene compiles its
textures as MuJoCo builtin ``flat`` textures of the right size and then writes these images into
``MjModel.tex_data`` before the render context uploads them: no image files, no compile-time cost.
"""
from __future__ import annotations

import colorsys
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

#: Light-wood to dark-wood base colours (RGB 0..1) of tables and floors [choice: the tables of the
#: real frames in ../shared/realframes are oak, beech and laminate].
WOOD_COLORS = [(0.62, 0.45, 0.28), (0.75, 0.58, 0.38), (0.45, 0.30, 0.18), (0.85, 0.70, 0.50),
               (0.35, 0.22, 0.13), (0.70, 0.52, 0.36)]


def _smooth_noise(rng: np.random.Generator, n: int, cells: int) -> np.ndarray:
    """(n, n) float32 noise in about [-1, 1] with features about n / cells pixels large."""
    g = rng.standard_normal((cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(g, (n, n), interpolation=cv2.INTER_CUBIC)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def jitter_color(rng: np.random.Generator, rgb, hue: float = 0.05, sat: float = 0.15, val: float = 0.15) -> tuple:
    """``rgb`` (0..1) with its hue, saturation and value moved by up to the given amounts."""
    h, s, v = colorsys.rgb_to_hsv(*np.clip(rgb, 0, 1))
    h = (h + rng.uniform(-hue, hue)) % 1.0
    s = float(np.clip(s + rng.uniform(-sat, sat), 0, 1))
    v = float(np.clip(v + rng.uniform(-val, val), 0.02, 1))
    return colorsys.hsv_to_rgb(h, s, v)


def random_color(rng: np.random.Generator) -> tuple:
    """Any colour: uniform hue, saturation and value skewed to what rooms and products show."""
    return colorsys.hsv_to_rgb(rng.random(), rng.random() ** 1.5, 0.1 + 0.9 * rng.random() ** 0.7)


def wood(rng: np.random.Generator, n: int, base=None) -> np.ndarray:
    """Wood grain: warped stripes of a base colour, sometimes with plank seams."""
    base = np.asarray(jitter_color(rng, base if base is not None else WOOD_COLORS[rng.integers(len(WOOD_COLORS))]))
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    freq = rng.uniform(6, 30)
    warp = _smooth_noise(rng, n, 4) * rng.uniform(0.2, 1.0) + _smooth_noise(rng, n, 12) * 0.15
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (x * freq + warp))
    shade = 1 - rng.uniform(0.05, 0.3) * grain ** rng.uniform(1, 4) + 0.04 * _smooth_noise(rng, n, 30)
    img = base[None, None, :] * shade[..., None]
    if rng.random() < 0.4:                                  # planks: dark seams across the grain direction
        planks = int(rng.integers(2, 6))
        seam = (np.abs((x * planks) % 1.0) < 0.01)
        img[seam] *= 0.6
        offsets = rng.uniform(0.85, 1.15, planks)         # each plank its own tone
        img *= offsets[np.minimum((x * planks).astype(int), planks - 1)][..., None]
    if rng.random() < 0.5:
        img = img.transpose(1, 0, 2)
    return _to_u8(img)


def carpet(rng: np.random.Generator, n: int) -> np.ndarray:
    """Carpet: fine speckle of two or three colours over a blotchy base."""
    k = int(rng.integers(2, 4))
    base = np.asarray(random_color(rng)) * rng.uniform(0.3, 0.9)
    colors = np.array([jitter_color(rng, base, 0.08, 0.3, 0.3) for _ in range(k)])
    idx = rng.integers(0, k, (n, n))
    img = colors[idx] * (1 + 0.15 * _smooth_noise(rng, n, 8))[..., None]
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), rng.uniform(0.3, 0.9))
    return _to_u8(img)


def checker(rng: np.random.Generator, n: int) -> np.ndarray:
    a, b = np.asarray(random_color(rng)), np.asarray(random_color(rng))
    cells = int(rng.integers(2, 16))
    y, x = np.mgrid[0:n, 0:n] * cells // n
    img = np.where(((x + y) % 2 == 0)[..., None], a, b)
    return _to_u8(img)


def gradient(rng: np.random.Generator, n: int) -> np.ndarray:
    a, b = np.asarray(random_color(rng)), np.asarray(random_color(rng))
    t = np.linspace(0, 1, n, dtype=np.float32)[:, None, None] * np.ones((1, n, 1), np.float32)
    if rng.random() < 0.5:
        t = t.transpose(1, 0, 2)
    return _to_u8(a * (1 - t) + b * t)


def flat(rng: np.random.Generator, n: int, color=None) -> np.ndarray:
    """One colour with a little low-frequency shading and pixel noise (no real surface is uniform)."""
    c = np.asarray(color if color is not None else random_color(rng))
    img = c * (1 + rng.uniform(0, 0.1) * _smooth_noise(rng, n, 6))[..., None]
    img = img + rng.normal(0, rng.uniform(0, 0.03), img.shape)
    return _to_u8(img)


def noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """Coloured multi-scale noise (marble, granite, fabric prints)."""
    img = np.zeros((n, n, 3), np.float32)
    for cells in (3, 10, 40):
        img += _smooth_noise(rng, n, cells)[..., None] * np.asarray(random_color(rng), np.float32) * rng.uniform(0.1, 0.5)
    img = np.asarray(random_color(rng), np.float32) + img
    return _to_u8(img)


def stripes(rng: np.random.Generator, n: int) -> np.ndarray:
    """Bands of colour: the labels and prints of packaged products."""
    k = int(rng.integers(2, 6))
    colors = np.array([random_color(rng) for _ in range(k)])
    edges = np.sort(rng.random(k - 1))
    t = np.linspace(0, 1, n)
    band = np.searchsorted(edges, t)
    img = colors[band][:, None, :] * np.ones((1, n, 1))
    if rng.random() < 0.5:
        img = img.transpose(1, 0, 2)
    return _to_u8(img)


def two_tone(rng: np.random.Generator, n: int) -> np.ndarray:
    """Two colours split by a line, often one of them dark: two-coloured products and tools."""
    a = np.asarray(random_color(rng))
    b = np.asarray(jitter_color(rng, (0.08, 0.08, 0.08), 0.5, 0.2, 0.08) if rng.random() < 0.5 else random_color(rng))
    y, x = np.mgrid[0:n, 0:n] / n
    angle = rng.uniform(0, np.pi)
    side = (x - 0.5) * np.cos(angle) + (y - 0.5) * np.sin(angle) > rng.uniform(-0.3, 0.3)
    return _to_u8(np.where(side[..., None], a, b))


@lru_cache(maxsize=None)
def _scan(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    return img[..., ::-1].copy()


def scanned(rng: np.random.Generator, n: int, files: list[Path]) -> np.ndarray:
    """A random crop of one of the scanned texture maps, resized to n x n, sometimes hue-shifted."""
    img = _scan(str(files[rng.integers(len(files))]))
    h, w = img.shape[:2]
    s = int(rng.uniform(0.3, 1.0) * min(h, w))
    y0, x0 = rng.integers(0, h - s + 1), rng.integers(0, w - s + 1)
    crop = cv2.resize(img[y0:y0 + s, x0:x0 + s], (n, n), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        hsv = cv2.cvtColor(crop, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = (hsv[..., 0].astype(int) + int(rng.integers(0, 180))) % 180
        crop = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return crop


def mean_color(img: np.ndarray) -> tuple:
    """The mean RGB (0..1) of a texture: an object "the same colour as the table" takes this."""
    return tuple(float(c) for c in img.reshape(-1, 3).mean(0) / 255.0)
