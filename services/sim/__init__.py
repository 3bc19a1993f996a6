"""The simulated world: MuJoCo physics and headless RGB-D rendering standing in for the arm and camera.

MuJoCo reads ``MUJOCO_GL`` when it is first imported, so it is set here, before any submodule
imports mujoco: EGL renders headless on the CPU (software Mesa) with no display.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
