"""What clicks on real frames select: overlays of ``../shared/realframes``, every backend side by side.

Run as ``python -m bench.realframes [FOLDER]`` (default ``../shared/realframes`` beside the
repository; nothing to do, and said so, where it is missing). For each recording named in
``bench/realframes_clicks.toml`` it runs ``python -m services.vision overlay`` (the command a user
runs) with those clicks and every registered backend, writes the image to
``bench/results/overlays/<recording>.png`` (not committed: the frames' licence allows development
use only) and records per backend the time per click, how many clicks selected something, and the
largest share of the image one selected mask covered (a mask that swallows a table or a background
structure covers far more than any object: a third of the image and more).
There are no labels for these frames: the IoU is for the eye, on the images.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from bench.common import RESULTS_DIR, row, write_results
from services.vision.segmentation import BACKENDS

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FRAMES = REPO.parent / "shared" / "realframes"
CLICKS = Path(__file__).with_name("realframes_clicks.toml")
OVERLAYS = RESULTS_DIR / "overlays"


def overlay(recording: Path, clicks: list[list[int]], out: Path) -> dict:
    """Run the user's overlay command on one recording; its JSON report."""
    cmd = [sys.executable, "-m", "services.vision", "overlay", "--replay", str(recording), "--out", str(out), "--json"]
    cmd += [a for u, v in clicks for a in ("--at", f"{u},{v}")]
    cmd += [a for name in sorted(BACKENDS) for a in ("--backend", name)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def main(argv: list[str]) -> int:
    frames = Path(argv[0]) if argv else DEFAULT_FRAMES
    if not frames.is_dir():
        print(f"bench.realframes: no folder {frames}: nothing to draw")
        return 0
    OVERLAYS.mkdir(parents=True, exist_ok=True)
    per_backend: dict[str, dict[str, list[float]]] = {}
    for name, entry in tomllib.loads(CLICKS.read_text()).items():
        recording = frames / name
        if not recording.is_dir():
            print(f"  {name}: not in {frames}, skipped")
            continue
        report = overlay(recording, entry["at"], OVERLAYS / f"{name}.png")
        for panel in report["panels"]:
            stats = per_backend.setdefault(panel["backend"], {"s": [], "found": [], "share": []})
            stats["s"].append(panel["seconds_per_click"])
            stats["found"] += [c["name"] is not None for c in panel["clicks"]]
            stats["share"] += [c["image_share"] for c in panel["clicks"]]
        print(f"  {name}: -> {OVERLAYS / (name + '.png')}")
    rows = []
    for backend, stats in sorted(per_backend.items()):
        rows += [
            row(f"{backend}: time per click, median over recordings", np.median(stats["s"]), "s", "issue 12: <= 0.3 s "
                "at 640x480 (learned)", n=len(stats["s"])),
            row(f"{backend}: clicks that selected an object", np.mean(stats["found"]), "", "every click is on an object",
                n=len(stats["found"])),
            row(f"{backend}: largest image share of one selected mask", np.max(stats["share"]), "",
                "issue 12: a soup can's mask covered 0.43", n=len(stats["share"])),
        ]
    write_results("realframes", rows, notes=f"overlays in {OVERLAYS} (not committed); clicks in {CLICKS.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
