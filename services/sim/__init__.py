"""The simulated world: MuJoCo physics and headless RGB-D rendering standing in for the arm and camera.

MuJoCo reads ``MUJOCO_GL`` when it is first imported, so it is set here, before any submodule
imports mujoco: EGL renders headless on the CPU (software Mesa) with no display.
"""
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

#: The scanned YCB objects shipped with the package (one folder each, ``collision_vhacd.obj`` in it):
#: rendered by the data generator, and the scanned objects of tests and ``make eval`` on a clean clone.
SCANNED_ASSET_DIR = Path(__file__).parent / "assets" / "ycb"
