"""The learned, click-prompted segmentation backend (``learned``): the clicked object's mask, class and
confidence from a small network trained on generated scenes (``train.py``, ``make train``).

``segment_at(frame, pixel_uv)``:
1. the depth at the click (``click_crop.click_depth``) sizes a square crop ``CropParams.width_m``
   wide at that depth, resampled to the network's size: the same physical scale at any distance
   and any frame resolution;
2. the network (``network.py``) gives the clicked object's mask, class probabilities and its own
   estimate of the mask's IoU; below ``min_confidence`` (a click on the table, the floor, a wall)
   the answer is "nothing here" (``[]``);
3. a mask that reaches the crop's border is cut off by it: the crop is widened by ``widen_factor``
   (at most ``max_widen`` times) and the network asked again;
4. the mask is pasted back at the frame's full size and the piece connected to the click kept.

``segment(frame)`` (no click: the known-object search) clicks a coarse grid of pixels in batches
and keeps the most confident masks that do not overlap.

No camera pose is needed (a real recording has none). CUDA when available, CPU otherwise.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from services.core.frames import RGBD
from services.vision.segmentation.base import Instance, Segmenter, WeightsError
from services.vision.segmentation.click_crop import (CropParams, CropWindow, click_depth, crop_window, cut_crop,
                                                     network_input, paste_back)
from services.vision.segmentation.network import ClickSegNet, NetworkShape

#: The weights ``make train`` writes and the repository ships, with their model card beside them.
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "learned.pt"
WEIGHTS_FORMAT = "hitl-click-segmenter"
WEIGHTS_VERSION = 1


@dataclass(frozen=True)
class LearnedConfig:
    """Settings of the learned backend."""

    weights: Path = DEFAULT_WEIGHTS
    """The weights file (``python -m services.vision.segmentation.train --out``)."""
    min_confidence: float = 0.4
    """[choice] The network's predicted IoU below which a click finds nothing (trained to be 0 on the
    support and background). On the held-back generated scenes (model card, ``sweep``): 0.4 leaves
    95 % of clicks on the support or background empty and finds 95 % of the objects; 0.5 leaves
    97 % empty but finds 92 %; 0.3 leaves 92 % empty."""
    mask_threshold: float = 0.5
    """[choice] Probability above which a pixel is on the object."""
    widen_factor: float = 1.6
    """[choice] (issue 12) A mask touching the crop's border is re-segmented in a crop this much wider ..."""
    max_widen: int = 2
    """... at most this many times (0.24 m -> 0.38 m -> 0.61 m)."""
    border_px: int = 1
    """A mask within this many crop pixels of the border touches it."""
    grid_cells: tuple[int, int] = (10, 8)
    """[choice] ``segment`` (no click) clicks the centres of this many cells (columns, rows)."""
    max_overlap: float = 0.3
    """[choice] ``segment`` drops a mask whose share already covered by a more confident one exceeds this."""
    batch_size: int = 32
    """[choice] Crops per network call in ``segment``."""
    device: str | None = None
    """``cuda`` or ``cpu``; None: CUDA when available."""
    threads: int = 1
    """Torch CPU threads [choice]: one. An 80 px crop gains little from more, and when another process
    keeps a core busy (the wheelchair computer runs every service) torch's threads wait on each other:
    measured here with a training run on the other core, 0.047 s per click with one thread against
    0.72 s with two (``bench/vision.py``'s first run of the learned backend had two)."""

    def __post_init__(self) -> None:
        for name in ("min_confidence", "mask_threshold", "max_overlap"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.widen_factor <= 1.0:
            raise ValueError(f"widen_factor must be > 1, got {self.widen_factor!r}")
        if self.max_widen < 0 or self.border_px < 0:
            raise ValueError(f"max_widen and border_px must be >= 0, got {self.max_widen!r}, {self.border_px!r}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads!r}")
        if len(self.grid_cells) != 2 or min(self.grid_cells) < 1 or self.batch_size < 1:
            raise ValueError(f"grid_cells must be two counts >= 1 and batch_size >= 1, got "
                             f"{self.grid_cells!r}, {self.batch_size!r}")
        if self.device not in (None, "cpu", "cuda"):
            raise ValueError(f"device must be 'cpu', 'cuda' or None, got {self.device!r}")


def load_weights(path: Path, device: torch.device) -> tuple[ClickSegNet, CropParams, tuple[str, ...]]:
    """The network, its crop parameters and its classes from a weights file; WeightsError if unusable."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no weights file (train them with `make train`, or "
                           f"`python -m services.vision.segmentation.train --out {path}`)")
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:                     # torch raises many kinds on a damaged file
        raise WeightsError(f"{path}: not a readable weights file ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(f"{path}: not a {WEIGHTS_FORMAT} weights file")
    if blob.get("version") != WEIGHTS_VERSION:
        raise WeightsError(f"{path}: weights format version {blob.get('version')!r}, this code reads {WEIGHTS_VERSION}")
    try:
        shape = NetworkShape.from_dict(blob["shape"])
        crop = CropParams(**{**blob["crop"], "depth_window_px": tuple(blob["crop"]["depth_window_px"])})
        classes = tuple(str(c) for c in blob["classes"])
        if len(classes) != shape.n_classes:
            raise ValueError(f"{len(classes)} class names for {shape.n_classes} class outputs")
        net = ClickSegNet(shape)
        net.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise WeightsError(f"{path}: does not match the network's architecture ({exc})") from None
    return net.to(device).eval(), crop, classes


def save_weights(path: Path, net: ClickSegNet, classes: Sequence[str], crop: CropParams) -> None:
    """Write what :func:`load_weights` reads: the architecture, the crop, the classes and the weights."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    torch.save({"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "shape": net.shape.to_dict(),
                "crop": {**asdict(crop), "depth_window_px": list(crop.depth_window_px)},
                "classes": list(classes), "state_dict": state}, path)


@dataclass(frozen=True)
class _Query:
    """One click to segment: where, and the crop it is seen through."""

    pixel_uv: tuple[float, float]
    window: CropWindow
    widened: int = 0


@dataclass
class _Answer:
    query: _Query
    prob: np.ndarray                 # (S, S) mask probability in the crop
    class_probs: np.ndarray          # (n_classes,)
    iou: float                       # predicted IoU


class LearnedSegmenter(Segmenter):
    """The ``learned`` backend: ``LearnedSegmenter(LearnedConfig(...))`` or keyword settings
    (``LearnedSegmenter(weights=path)``), as ``make_segmenter("learned", ...)`` passes them."""

    name = "learned"

    def __init__(self, config: LearnedConfig | None = None, **overrides) -> None:
        config = replace(config or LearnedConfig(), **overrides)
        self.config = config
        want = config.device or ("cuda" if torch.cuda.is_available() else "cpu")
        if want == "cuda" and not torch.cuda.is_available():
            raise WeightsError("device 'cuda' asked for, but torch sees no CUDA device")
        self.device = torch.device(want)
        if self.device.type == "cpu":
            torch.set_num_threads(config.threads)
        self.net, self.crop, self.classes = load_weights(config.weights, self.device)

    # -- the network on a batch of crops --------------------------------------------------------

    def _run(self, frame: RGBD, queries: Sequence[_Query]) -> list[_Answer]:
        k = frame.intrinsics
        inputs = []
        for q in queries:
            color, depth, _ = cut_crop(frame.color_rgb, frame.depth_m, q.window, self.crop.size_px)
            inputs.append(network_input(color, depth, q.window, k.fx_px, self.crop))
        out: list[_Answer] = []
        for i in range(0, len(inputs), self.config.batch_size):
            x = torch.from_numpy(np.stack(inputs[i:i + self.config.batch_size])).to(self.device)
            with torch.inference_mode():
                pred = self.net(x)
            probs = torch.sigmoid(pred.mask_logits).cpu().numpy()
            classes = torch.softmax(pred.class_logits, dim=1).cpu().numpy()
            ious = torch.sigmoid(pred.iou_logit).cpu().numpy()
            out += [_Answer(q, probs[j], classes[j], float(ious[j]))
                    for j, q in enumerate(queries[i:i + self.config.batch_size])]
        return out

    def _touches_border(self, prob: np.ndarray) -> bool:
        b = self.config.border_px + 1
        on = prob > self.config.mask_threshold
        return bool(on[:b].any() or on[-b:].any() or on[:, :b].any() or on[:, -b:].any())

    def _answers(self, frame: RGBD, queries: Sequence[_Query]) -> list[_Answer]:
        """The network's answers, re-asked in wider crops while a confident mask reaches the border."""
        answers = self._run(frame, queries)
        k = frame.intrinsics
        for _ in range(self.config.max_widen):
            again = [i for i, a in enumerate(answers) if a.iou >= self.config.min_confidence
                     and a.query.widened < self.config.max_widen and self._touches_border(a.prob)]
            if not again:
                break
            wider = []
            for i in again:
                q = answers[i].query
                width_m = self.crop.width_m * self.config.widen_factor ** (q.widened + 1)
                wider.append(_Query(q.pixel_uv, crop_window(frame.shape, k.fx_px, k.fy_px, q.pixel_uv,
                                                            q.window.depth_m, width_m), q.widened + 1))
            for i, a in zip(again, self._run(frame, wider)):
                # A wider view that loses the object (confidence drops) keeps the narrower answer.
                if a.iou >= self.config.min_confidence:
                    answers[i] = a
        return answers

    def _instance(self, frame: RGBD, answer: _Answer) -> Instance | None:
        if answer.iou < self.config.min_confidence:
            return None
        full = paste_back(answer.prob, answer.query.window) > self.config.mask_threshold
        mask = _piece_at(full, answer.query.pixel_uv)
        if mask is None:
            return None
        scores = {name: float(p) for name, p in zip(self.classes, answer.class_probs)}
        best = max(scores, key=scores.get)
        # Confidence for the vote (sec. 4.2): how sure of the class, times how sure of the mask.
        return Instance.from_mask(mask, best, float(np.clip(scores[best] * answer.iou, 0.0, 1.0)), scores)

    def _query(self, frame: RGBD, pixel_uv: tuple[float, float]) -> _Query | None:
        z = click_depth(frame.depth_m, pixel_uv, self.crop)
        if z is None:
            return None
        k = frame.intrinsics
        return _Query(tuple(pixel_uv), crop_window(frame.shape, k.fx_px, k.fy_px, pixel_uv, z, self.crop.width_m))

    # -- the Segmenter interface ------------------------------------------------------------------

    def segment_at(self, frame: RGBD, pixel_uv: tuple[float, float]) -> list[Instance]:
        h, w = frame.shape
        u, v = pixel_uv
        if not (0 <= u < w and 0 <= v < h):
            raise ValueError(f"pixel ({u:g}, {v:g}) is outside the {w}x{h} image")
        query = self._query(frame, pixel_uv)
        if query is None:                            # no depth anywhere near the click
            return []
        inst = self._instance(frame, self._answers(frame, [query])[0])
        return [] if inst is None else [inst]

    def segment(self, frame: RGBD) -> list[Instance]:
        h, w = frame.shape
        cols, rows = self.config.grid_cells
        pixels = [((i + 0.5) * w / cols, (j + 0.5) * h / rows) for j in range(rows) for i in range(cols)]
        queries = [q for q in (self._query(frame, p) for p in pixels) if q is not None]
        found = [inst for inst in (self._instance(frame, a) for a in self._answers(frame, queries)) if inst is not None]
        kept: list[Instance] = []
        covered = np.zeros((h, w), bool)
        for inst in sorted(found, key=lambda i: -i.confidence):
            overlap = np.count_nonzero(inst.mask & covered) / inst.area_px
            if overlap > self.config.max_overlap:
                continue
            mask = inst.mask & ~covered              # masks of one call do not overlap
            if not mask.any():
                continue
            kept.append(Instance.from_mask(mask, inst.class_name, inst.confidence, inst.class_scores))
            covered |= mask
        return kept


def _piece_at(mask: np.ndarray, pixel_uv: tuple[float, float]) -> np.ndarray | None:
    """The connected piece of ``mask`` that holds the pixel, or else the piece nearest to it."""
    if not mask.any():
        return None
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n == 2:
        return mask
    h, w = mask.shape
    u, v = min(int(round(pixel_uv[0])), w - 1), min(int(round(pixel_uv[1])), h - 1)
    if labels[v, u] > 0:
        return labels == labels[v, u]
    ys, xs = np.nonzero(labels)
    nearest = np.argmin((xs - u) ** 2 + (ys - v) ** 2)
    return labels == labels[ys[nearest], xs[nearest]]
