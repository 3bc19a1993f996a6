"""Training the click-prompted segmenter (``network.py``) on generated scenes.

    python -m services.vision.segmentation.train --data DIR [--data DIR2 ...] [--heldback DIR]
        --out services/vision/segmentation/weights/learned.pt [--minutes 40 | --epochs N] [--seed 0]

``DIR`` holds scenes in the generator's data contract (``python -m services.sim generate``:
``scene_NNNNNN.npz`` with ``color_rgb``, ``depth_m``, ``instance_ids``, ``class_names``,
``support_mask``, ``K``, ...). Each pass over the scenes draws new samples from every scene:

* clicks on each visible object -- mostly well inside it, some anywhere on it, edges included --
  whose target is that object's mask in the crop;
* clicks on the support and on the background, whose target is an empty mask and an IoU of 0
  (what teaches the network to say "nothing here").

Each crop is augmented (colour, hue, blur, noise, depth noise and holes, crop scale, mirror) before
it becomes the network's input (``click_crop.network_input``, what the backend shows it too).
Loss: BCE + Dice on the mask, cross-entropy on the class, BCE on the predicted IoU against the IoU
the predicted mask really has. With ``--heldback`` the result is scored there through the backend
itself (``LearnedSegmenter.segment_at``): mean IoU of clicked objects, class accuracy, and how
often a click on the support or background gives nothing. The weights go to ``--out`` and a model
card (seed, data, classes, metrics) beside them (same name, ``.json``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.segmentation.click_crop import (CropParams, click_depth, crop_window, cut_crop,
                                                     network_input)
from services.vision.segmentation.base import WeightsError
from services.vision.segmentation.learned import LearnedConfig, LearnedSegmenter, save_weights
from services.vision.segmentation.network import ClickSegNet, NetworkShape, count_parameters
from services.vision.segmentation.scoring import MIN_CLICKABLE_PX, click_points, iou

#: What each scene file holds that training reads (the rest of the contract is for detection).
SCENE_KEYS = ("color_rgb", "depth_m", "instance_ids", "class_names", "support_mask", "K")


#: [choice] Torch threads of the training step on the CPU. One, with the samples made in one worker
#: process beside it: on 2 cores shared with other work, 2 threads (OpenMP waits by spinning) ran
#: 4x slower a sample than 1 (measured here: 0.11 vs 0.024 CPU-s a sample).
TRAIN_THREADS = 1


class DataError(ValueError):
    """A data folder or scene file that does not follow the generator's data contract."""


@dataclass(frozen=True)
class TrainParams:
    """How samples are drawn, augmented and weighted."""

    batch_size: int = 16
    """[choice] 16 crops a step: in a budget of minutes, more (noisier) steps learn faster than fewer."""
    learning_rate: float = 2e-3
    """[choice] AdamW's peak rate, after a 3 % warm-up, cosine decay to 2 % of it."""
    weight_decay: float = 1e-4
    object_clicks: int = 6
    """[choice] Object clicks drawn per scene and pass (objects in turn, in random order)."""
    background_clicks: int = 2
    """[choice] Clicks on the support or background per scene and pass (empty target)."""
    support_share: float = 0.6
    """[choice] ... of which on the support surface (the rest on walls, floor, structures)."""
    edge_click_share: float = 0.3
    """[choice] Share of object clicks anywhere on the object (edges included); the others lie in its
    inner part (at least 40 % of its largest inner distance from the boundary)."""
    min_object_crop_px: int = 12
    """[choice] An object covering fewer crop pixels than this (1 cm^2 at 0.24 m) is not clicked."""
    wide_crop_shares: tuple[float, float] = (0.2, 0.12)
    """[choice] Shares of crops 1.6x and 2.56x wider (the backend's widened retries on large objects)."""
    crop_scale_jitter: float = 0.2
    """[choice] Crop width x exp(U(-0.2, 0.2)): depth at the click is not exact on a real camera."""
    shuffle_buffer: int = 512
    """[choice] Samples pooled before a batch is drawn from them (mixing some 70 scenes)."""
    dice_weight: float = 1.0
    class_weight: float = 0.3
    iou_weight: float = 0.5

    def __post_init__(self) -> None:
        for name in ("batch_size", "object_clicks", "min_object_crop_px", "shuffle_buffer"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.background_clicks < 0:
            raise ValueError(f"background_clicks must be >= 0, got {self.background_clicks!r}")
        for name in ("support_share", "edge_click_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.learning_rate <= 0 or sum(self.wide_crop_shares) > 1 or min(self.wide_crop_shares) < 0:
            raise ValueError("learning_rate must be > 0 and wide_crop_shares non-negative, summing to <= 1")


# ------------------------------------------------------------------------------------------------
# Scenes


def scene_files(folder: Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: no such data folder")
    files = sorted(folder.glob("scene_*.npz"))
    if not files:
        raise DataError(f"{folder}: no scene_NNNNNN.npz files (write them with `python -m services.sim generate`)")
    return files


def load_scene(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in SCENE_KEYS if k not in data]
            if missing:
                raise DataError(f"{path}: missing {', '.join(missing)} (the data contract's arrays)")
            return {k: data[k] for k in SCENE_KEYS}
    except (OSError, ValueError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: not a readable scene file ({exc})") from None


def scene_frame(scene: dict[str, np.ndarray], with_pose: bool = False) -> RGBD:
    """The scene as a camera frame; without its camera pose (a real frame has none) unless ``with_pose``
    (the robot's frames have one: the benchmark gives it, as the model-free backend's gravity prior)."""
    K = scene["K"]
    h, w = scene["depth_m"].shape
    k = Intrinsics(width_px=w, height_px=h, fx_px=float(K[0, 0]), fy_px=float(K[1, 1]),
                   cx_px=float(K[0, 2]), cy_px=float(K[1, 2]))
    return RGBD(color_rgb=scene["color_rgb"], depth_m=scene["depth_m"].astype(np.float32), intrinsics=k,
                T_base_cam=scene["T_base_cam"] if with_pose else None)


def dataset_classes(folders: Sequence[Path]) -> list[str]:
    """Every class name in the scenes of ``folders``, sorted (the network's class list)."""
    names: set[str] = set()
    for folder in folders:
        for path in scene_files(folder):
            with np.load(path, allow_pickle=False) as data:
                names.update(str(n) for n in data["class_names"])
    if not names:
        raise DataError("the scenes name no object classes")
    return sorted(names)


# ------------------------------------------------------------------------------------------------
# Samples


@dataclass(frozen=True)
class Click:
    pixel_uv: tuple[int, int]
    object_id: int              # 0: support or background


def draw_clicks(scene: dict[str, np.ndarray], params: TrainParams, rng: np.random.Generator) -> list[Click]:
    ids = scene["instance_ids"].astype(np.int32)
    valid = scene["depth_m"] > 0
    clicks = []
    objects = [int(k) for k in np.unique(ids) if k > 0]
    rng.shuffle(objects)
    inner = {}
    for n in range(min(params.object_clicks, 3 * len(objects))):
        k = objects[n % len(objects)] if objects else None
        if k is None:
            break
        if k not in inner:
            mask = (ids == k) & valid
            if np.count_nonzero(mask) < 20:
                inner[k] = None
                continue
            dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
            inner[k] = (np.flatnonzero(mask.ravel()), np.flatnonzero((dist >= 0.4 * dist.max()).ravel()))
        if inner[k] is None:
            continue
        anywhere, deep = inner[k]
        pick = anywhere if rng.random() < params.edge_click_share else deep
        idx = int(pick[rng.integers(len(pick))])
        clicks.append(Click((idx % ids.shape[1], idx // ids.shape[1]), k))
    support = np.flatnonzero((scene["support_mask"] & valid & (ids == 0)).ravel())
    other = np.flatnonzero((~scene["support_mask"] & valid & (ids == 0)).ravel())
    for _ in range(params.background_clicks):
        pool = support if (rng.random() < params.support_share and support.size) or not other.size else other
        if pool.size:
            idx = int(pool[rng.integers(len(pool))])
            clicks.append(Click((idx % ids.shape[1], idx // ids.shape[1]), 0))
    return clicks


def _augment_colour(color: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-12, 12)) % 180
    hsv[..., 1] *= rng.uniform(0.6, 1.4)
    hsv[..., 2] *= rng.uniform(0.6, 1.4)
    rgb = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    rgb *= rng.uniform(0.85, 1.15, size=3)                      # white balance
    mean = rgb.mean()
    rgb = (rgb - mean) * rng.uniform(0.7, 1.3) + mean           # contrast
    if rng.random() < 0.1:
        rgb[:] = rgb.mean(axis=2, keepdims=True)                # grey
    if rng.random() < 0.3:
        rgb = cv2.GaussianBlur(rgb, (0, 0), rng.uniform(0.4, 1.3))
    rgb += rng.normal(0, rng.uniform(0, 5), rgb.shape)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def _augment_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    depth = depth.copy()
    valid = depth > 0
    if rng.random() < 0.5:                                      # more noise than the sensor model's
        depth[valid] += rng.normal(0, rng.uniform(0, 0.0015), int(valid.sum())) * (depth[valid] / 0.5) ** 2
    s = depth.shape[0]
    if rng.random() < 0.5:                                      # holes: blobs anywhere
        for _ in range(int(rng.integers(1, 5))):
            centre = tuple(int(c) for c in rng.integers(0, s, 2))
            axes = tuple(int(a) for a in rng.integers(1, s // 8, 2))
            cv2.ellipse(depth, centre, axes, float(rng.uniform(0, 180)), 0, 360, 0.0, -1)
    if rng.random() < 0.4:                                      # holes at depth edges
        gy, gx = np.gradient(depth)
        edge = (np.hypot(gx, gy) > 0.01) & (rng.random(depth.shape) < 0.6)
        depth[cv2.dilate(edge.astype(np.uint8), np.ones((2, 2), np.uint8)) > 0] = 0.0
    if rng.random() < 0.3:                                      # scattered dropouts
        depth[rng.random(depth.shape) < rng.uniform(0, 0.08)] = 0.0
    return depth


def make_sample(scene: dict[str, np.ndarray], click: Click, crop: CropParams, params: TrainParams,
                rng: np.random.Generator, augment: bool = True) -> tuple[np.ndarray, np.ndarray] | None:
    """(network input, soft target mask) for one click, or None when it cannot be cropped or the
    object covers too little of the crop."""
    depth_m = scene["depth_m"]
    z = click_depth(depth_m, click.pixel_uv, crop)
    if z is None:
        return None
    K = scene["K"]
    scale = 1.0
    if augment:
        r = rng.random()
        wide, wider = params.wide_crop_shares
        scale = 1.6 if r < wide else (2.56 if r < wide + wider else 1.0)
        scale *= math.exp(rng.uniform(-params.crop_scale_jitter, params.crop_scale_jitter))
    win = crop_window(depth_m.shape, float(K[0, 0]), float(K[1, 1]), click.pixel_uv, z, crop.width_m * scale)
    target_full = scene["instance_ids"] == click.object_id if click.object_id else None
    color, depth, target = cut_crop(scene["color_rgb"], depth_m, win, crop.size_px, target_full)
    if target is None:
        target = np.zeros((crop.size_px, crop.size_px), np.float32)
    elif target.sum() < params.min_object_crop_px:
        return None
    if augment:
        if rng.random() < 0.5:
            color, depth, target = color[:, ::-1].copy(), depth[:, ::-1].copy(), target[:, ::-1].copy()
        color = _augment_colour(color, rng)
        depth = _augment_depth(depth, rng)
    return network_input(color, depth, win, float(K[0, 0]), crop), target.astype(np.float32)


def sample_stream(files: Sequence[Path], classes: Sequence[str], crop: CropParams, params: TrainParams,
                  rng: np.random.Generator) -> Iterator[tuple[torch.Tensor, ...]]:
    """Endless shuffled batches (inputs, targets, class index or -1, is-object), scenes in a new order
    every pass and the samples of many scenes mixed in a buffer."""
    index = {name: i for i, name in enumerate(classes)}
    pool: list[tuple[np.ndarray, np.ndarray, int]] = []
    while True:
        for i in rng.permutation(len(files)):
            try:
                scene = load_scene(files[i])
            except DataError as exc:            # one damaged file does not end an hour's run
                print(f"skipped: {exc}", file=sys.stderr, flush=True)
                continue
            names = [str(n) for n in scene["class_names"]]
            for click in draw_clicks(scene, params, rng):
                sample = make_sample(scene, click, crop, params, rng)
                if sample is not None:
                    pool.append((*sample, index[names[click.object_id - 1]] if click.object_id else -1))
            while len(pool) >= max(params.shuffle_buffer, params.batch_size):
                take = rng.choice(len(pool), params.batch_size, replace=False)
                batch = [pool[j] for j in take]
                for j in sorted(take, reverse=True):
                    pool[j] = pool[-1]
                    pool.pop()
                yield _collate(batch)


class _Samples(torch.utils.data.IterableDataset):
    """``sample_stream`` in a worker process, so that cropping and augmenting overlap the training step."""

    def __init__(self, files, classes, crop, params, seed: int) -> None:
        self.args = (files, classes, crop, params)
        self.seed = seed

    def __iter__(self):
        torch.set_num_threads(1)
        return sample_stream(*self.args, np.random.default_rng(self.seed))


def _collate(batch) -> tuple[torch.Tensor, ...]:
    x = torch.from_numpy(np.stack([b[0] for b in batch]))
    y = torch.from_numpy(np.stack([b[1] for b in batch]))
    c = torch.tensor([b[2] for b in batch], dtype=torch.long)
    return x, y, c, c >= 0


# ------------------------------------------------------------------------------------------------
# Loss and one step


def losses(pred, target: torch.Tensor, cls: torch.Tensor, is_object: torch.Tensor,
           params: TrainParams) -> tuple[torch.Tensor, dict[str, float]]:
    logits = pred.mask_logits
    bce = F.binary_cross_entropy_with_logits(logits, target)
    prob = torch.sigmoid(logits)
    inter = (prob * target).sum(dim=(1, 2))
    dice = 1 - (2 * inter + 1) / (prob.sum(dim=(1, 2)) + target.sum(dim=(1, 2)) + 1)
    dice = dice[is_object].mean() if is_object.any() else logits.sum() * 0
    ce = F.cross_entropy(pred.class_logits[is_object], cls[is_object]) if is_object.any() else logits.sum() * 0
    with torch.no_grad():                       # the IoU the predicted mask really has (0 off objects)
        hard, truth = logits > 0, target > 0.5
        union = (hard | truth).sum(dim=(1, 2)).float()
        true_iou = torch.where(union > 0, (hard & truth).sum(dim=(1, 2)).float() / union.clamp(min=1),
                               torch.zeros_like(union)) * is_object.float()
    iou_loss = F.binary_cross_entropy_with_logits(pred.iou_logit, true_iou)
    total = bce + params.dice_weight * dice + params.class_weight * ce + params.iou_weight * iou_loss
    parts = {"loss": total, "bce": bce, "dice": dice, "ce": ce, "iou_loss": iou_loss}
    return total, {**{k: float(v.detach()) for k, v in parts.items()}, "batch_iou": float(true_iou[is_object].mean()) if is_object.any() else 0.0}


def learning_rate(progress: float, params: TrainParams) -> float:
    """Warm-up over the first 3 %, then cosine decay to 2 % of the peak (progress in [0, 1])."""
    if progress < 0.03:
        return params.learning_rate * max(progress / 0.03, 0.02)
    t = (progress - 0.03) / 0.97
    return params.learning_rate * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


# ------------------------------------------------------------------------------------------------
# Saving, and scoring through the backend


#: Confidence thresholds the held-back scoring reports side by side (``LearnedConfig.min_confidence``).
THRESHOLD_SWEEP = (0.0, 0.2, 0.3, 0.4, 0.5, 0.6)


def evaluate(weights: Path, files: Sequence[Path], min_px: int = MIN_CLICKABLE_PX, background_clicks: int = 2,
             seed: int = 1, threads: int = TRAIN_THREADS) -> dict:
    """Score the weights through the backend (``LearnedSegmenter.segment_at``) on held-back scenes:
    click every object of at least ``min_px`` pixels at its interior point, and a few support and
    background pixels of each scene. The backend runs with no confidence threshold, and the results
    are reported at each of THRESHOLD_SWEEP (the one shipped, ``LearnedConfig.min_confidence``, first)."""
    shipped = LearnedConfig().min_confidence
    segmenter = LearnedSegmenter(LearnedConfig(weights=weights, threads=threads, min_confidence=0.0))
    rng = np.random.default_rng(seed)
    objects, background, seconds = [], [], 0.0   # (predicted IoU, IoU, class right, class), predicted IoU
    for path in files:
        scene = load_scene(path)
        frame = scene_frame(scene)
        ids = scene["instance_ids"].astype(np.int32)
        names = [str(n) for n in scene["class_names"]]
        for k, uv in click_points(ids, min_px).items():
            start = time.perf_counter()
            found = segmenter.segment_at(frame, uv)
            seconds += time.perf_counter() - start
            if found:
                inst = found[0]
                objects.append((_predicted_iou(inst), iou(inst.mask, ids == k), inst.class_name == names[k - 1],
                                names[k - 1]))
            else:
                objects.append((0.0, 0.0, False, names[k - 1]))
        for click in draw_clicks(scene, TrainParams(object_clicks=1, background_clicks=background_clicks), rng):
            if click.object_id == 0:
                found = segmenter.segment_at(frame, click.pixel_uv)
                background.append(_predicted_iou(found[0]) if found else 0.0)

    def at(threshold: float) -> dict:
        ious = np.array([o[1] if o[0] >= threshold else 0.0 for o in objects])
        named = [o for o in objects if o[0] >= threshold]
        by_class: dict[str, list[float]] = {}
        for o, score in zip(objects, ious):
            by_class.setdefault(o[3], []).append(float(score))
        return {"min_confidence": threshold, "mean_iou": round(float(ious.mean()), 4) if len(ious) else 0.0,
                "median_iou": round(float(np.median(ious)), 4) if len(ious) else 0.0,
                "share_iou_above_0.8": round(float(np.mean(ious > 0.8)), 4) if len(ious) else 0.0,
                "found_share": round(len(named) / max(len(objects), 1), 4),
                "class_accuracy": round(sum(o[2] for o in named) / max(len(named), 1), 4),
                "background_empty_share": round(float(np.mean([b < threshold for b in background])), 4)
                if background else 1.0,
                "mean_iou_by_class": {c: round(float(np.mean(v)), 4) for c, v in sorted(by_class.items())}}

    result = {"scenes": len(files), "clicks": len(objects), "background_clicks": len(background),
              "seconds_per_click": round(seconds / max(len(objects), 1), 4), **at(shipped)}
    result["sweep"] = [{k: v for k, v in at(t).items() if k != "mean_iou_by_class"} for t in THRESHOLD_SWEEP]
    return result


def _predicted_iou(inst) -> float:
    """The network's predicted IoU of an instance (its confidence is class probability x predicted IoU)."""
    return inst.confidence / max(inst.class_scores[inst.class_name], 1e-9)


def _manifest(folder: Path) -> dict:
    path = Path(folder) / "manifest.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


# ------------------------------------------------------------------------------------------------
# The run


def train(data: Sequence[Path], out: Path, heldback: Path | None = None, minutes: float | None = None,
          epochs: float | None = None, seed: int = 0, params: TrainParams = TrainParams(),
          crop: CropParams = CropParams(), shape: NetworkShape | None = None, log=print,
          eval_scenes: int | None = None, threads: int = TRAIN_THREADS) -> dict:
    """Train, save the weights and the model card; returns the card."""
    if (minutes is None) == (epochs is None):
        raise ValueError("give exactly one of minutes or epochs")
    torch.manual_seed(seed)
    files = [f for folder in data for f in scene_files(folder)]
    classes = dataset_classes(data)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cpu":
        torch.set_num_threads(threads)
    shape = shape or NetworkShape(n_classes=len(classes))
    if shape.n_classes != len(classes):
        raise ValueError(f"the network has {shape.n_classes} classes, the data {len(classes)}")
    # Channels-last: oneDNN's convolutions run about 25 % faster so on the CPU (measured here).
    net = ClickSegNet(shape).to(device, memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=params.learning_rate, weight_decay=params.weight_decay)
    samples_per_pass = len(files) * (params.object_clicks + params.background_clicks)
    total_steps = None if epochs is None else max(1, int(epochs * samples_per_pass / params.batch_size))
    log(f"{len(files)} scenes, {len(classes)} classes, {count_parameters(net)} parameters, on {device}; "
        f"{'%g min' % minutes if minutes is not None else '%d steps' % total_steps}")
    start = time.perf_counter()
    step, seen, history = 0, 0, []
    net.train()
    # One worker: the sample sequence is a function of the seed alone.
    batches = torch.utils.data.DataLoader(_Samples(files, classes, crop, params, seed), batch_size=None,
                                          num_workers=1, prefetch_factor=4, persistent_workers=False)
    for x, y, c, obj in batches:
        elapsed = time.perf_counter() - start
        progress = elapsed / (60 * minutes) if minutes is not None else step / total_steps
        if progress >= 1.0:
            break
        for group in opt.param_groups:
            group["lr"] = learning_rate(progress, params)
        x = x.to(device).contiguous(memory_format=torch.channels_last)
        y, c, obj = y.to(device), c.to(device), obj.to(device)
        loss, parts = losses(net(x), y, c, obj, params)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        seen += len(x)
        history.append(parts)
        if step % 50 == 0:
            mean = {k: np.mean([h[k] for h in history[-50:]]) for k in parts}
            log(f"step {step} ({seen} samples, {elapsed / 60:.1f} min): " +
                " ".join(f"{k} {v:.3f}" for k, v in mean.items()))
    train_s = time.perf_counter() - start
    net.eval()
    save_weights(out, net, classes, crop)
    card = {"model": "click-prompted U-Net (services/vision/segmentation/network.py)",
            "weights": out.name, "seed": seed, "parameters": count_parameters(net),
            "weights_bytes": out.stat().st_size, "classes": classes, "crop": asdict(crop),
            "shape": shape.to_dict(), "train_params": asdict(params),
            "data": [{"folder": str(f), "scenes": len(scene_files(f)), "manifest": _manifest(f)} for f in data],
            "device": str(device), "train_seconds": round(train_s, 1), "steps": step, "samples": seen,
            "final_loss": {k: round(float(np.mean([h[k] for h in history[-50:]])), 4) for k in history[-1]}
            if history else {}}
    out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")   # scored below, or by --score-only
    if heldback is not None:
        card = score(out, heldback, eval_scenes, threads, log)
    log(f"-> {out} ({card['weights_bytes'] / 1e6:.1f} MB) and {out.with_suffix('.json')}")
    return card


def score(weights: Path, heldback: Path, eval_scenes: int | None = None, threads: int = TRAIN_THREADS, log=print) -> dict:
    """Score existing weights on held-back scenes and record the result in their model card."""
    card_path = Path(weights).with_suffix(".json")
    try:
        card = json.loads(card_path.read_text())
    except (OSError, ValueError):
        card = {"weights": Path(weights).name}
    held = scene_files(heldback)[:eval_scenes]
    log(f"scoring {weights} on {len(held)} held-back scenes of {heldback} ...")
    card["heldback"] = {"folder": str(heldback), "manifest": _manifest(heldback), **evaluate(weights, held, threads=threads)}
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    log(json.dumps({k: v for k, v in card["heldback"].items() if k != "manifest"}, indent=1))
    return card


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.vision.segmentation.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, action="append", default=[], metavar="DIR",
                   help="a folder of generated scenes (repeatable; required unless --score-only)")
    p.add_argument("--heldback", type=Path, default=None, metavar="DIR", help="held-back scenes to score on")
    p.add_argument("--eval-scenes", type=int, default=None, metavar="N", help="score on the first N held-back scenes")
    p.add_argument("--out", type=Path, required=True, metavar="WEIGHTS.pt")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=float, help="train for this long (wall clock)")
    budget.add_argument("--epochs", type=float, help="train for this many passes over the scenes")
    budget.add_argument("--score-only", action="store_true",
                        help="do not train: score the weights in --out on --heldback and update their model card")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=TRAIN_THREADS,
                   help=f"torch CPU threads of the training step (default {TRAIN_THREADS})")
    args = p.parse_args(argv)
    log = lambda line: print(line, flush=True)  # noqa: E731
    try:
        if args.score_only:
            if args.heldback is None:
                p.error("--score-only needs --heldback")
            score(args.out, args.heldback, args.eval_scenes, args.threads, log)
            return 0
        if not args.data or (args.minutes is None and args.epochs is None):
            p.error("training needs --data and one of --minutes or --epochs")
        train(args.data, args.out, args.heldback, args.minutes, args.epochs, args.seed, threads=args.threads,
              eval_scenes=args.eval_scenes, log=log)
    except (DataError, WeightsError) as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
