"""What the robot would pick, drawn over the camera image: the masks selected at the user's clicks.

``python -m services.vision overlay`` draws one panel per backend, side by side, so that a person
can see on their own frames what each click selects before anything moves: every click's mask is
filled in its own colour with its outline, the click is a cross, and a label gives the class name
and confidence, or "nothing" where no object was selected. The panel's title names the backend
and its time per click.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Distinct colours (RGB) for the clicks, in order; they repeat after the last.
PALETTE_RGB = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
               (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40))
#: How much of a masked pixel's colour is the click's colour.
FILL_ALPHA = 0.45
TITLE_HEIGHT_PX = 28


@dataclass(frozen=True)
class Pick:
    """What one click selected: its pixel, and the mask, class and confidence (None, "", 0 if nothing)."""

    pixel_uv: tuple[int, int]
    mask: np.ndarray | None
    class_name: str
    confidence: float


def draw_panel(color_rgb: np.ndarray, picks: list[Pick], title: str) -> np.ndarray:
    """The image with every pick drawn on it and a title bar above, (H + title, W, 3) uint8 RGB."""
    out = color_rgb.astype(np.float32).copy()
    h, w = color_rgb.shape[:2]
    scale = max(w / 640.0, 0.6)                  # text and lines grow with the image
    for i, pick in enumerate(picks):
        if pick.mask is not None:
            colour = np.array(PALETTE_RGB[i % len(PALETTE_RGB)], np.float32)
            out[pick.mask] = (1 - FILL_ALPHA) * out[pick.mask] + FILL_ALPHA * colour
    out = out.astype(np.uint8)
    for i, pick in enumerate(picks):
        colour = PALETTE_RGB[i % len(PALETTE_RGB)]
        if pick.mask is not None:
            contours, _ = cv2.findContours(pick.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(out, contours, -1, colour, max(int(2 * scale), 1))
        u, v = pick.pixel_uv
        cross = int(8 * scale)
        marker = colour if pick.mask is not None else (255, 0, 0)
        cv2.drawMarker(out, (u, v), (0, 0, 0), cv2.MARKER_CROSS, cross + 4, max(int(4 * scale), 2))
        cv2.drawMarker(out, (u, v), marker, cv2.MARKER_CROSS, cross, max(int(2 * scale), 1))
        text = f"{i + 1} {pick.class_name} {pick.confidence:.2f}" if pick.mask is not None else f"{i + 1} nothing"
        _label(out, text, (u + cross, v - cross), scale)
    bar = np.full((int(TITLE_HEIGHT_PX * scale), w, 3), 32, np.uint8)
    _label(bar, title, (6, int(TITLE_HEIGHT_PX * scale) - int(8 * scale)), scale, box=False)
    return np.vstack([bar, out])


def side_by_side(panels: list[np.ndarray], gap_px: int = 8) -> np.ndarray:
    """Panels of one height next to each other, a white gap between them."""
    h = panels[0].shape[0]
    gap = np.full((h, gap_px, 3), 255, np.uint8)
    parts = []
    for k, panel in enumerate(panels):
        parts += ([gap] if k else []) + [panel]
    return np.hstack(parts)


def _label(img: np.ndarray, text: str, origin: tuple[int, int], scale: float, box: bool = True) -> None:
    """White text on a dark box at ``origin`` (its baseline's left end), kept inside the image."""
    font, size, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, max(int(scale), 1)
    (tw, th), base = cv2.getTextSize(text, font, size, thick)
    h, w = img.shape[:2]
    x = int(np.clip(origin[0], 0, max(w - tw - 2, 0)))
    y = int(np.clip(origin[1], th + 2, h - base - 1))
    if box:
        cv2.rectangle(img, (x - 2, y - th - 2), (x + tw + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), font, size, (255, 255, 255), thick, cv2.LINE_AA)
