"""Default stored grasps for a model that comes without a grasp file (``add NAME --mesh F --grasps auto``).

The dissertation stores "pre-defined good-quality grasp poses" with each model (sec. 7.1) and
leaves making them to whoever prepares the database. Without a grasp file, a model gets the grasps
a person would first try on it [choice]: along each axis of its principal frame (the eigenvectors
of the points' covariance, the axes of a box or a can), approaching the face that axis leaves,
closing across the narrower of the two other axes, the fingertips the desired grasp depth d_gd
(sec. 6.1) past the face, as in the universal default grasp of path b1. A grasp whose opening would
exceed the 2F-85's stroke is left out. They come ordered with the model's own +z approach first
(straight down when the model stands as it was scanned or drawn), then the others. The refinement
(sec. 7.1: "the grasp refinement module can still be used to ensure no collision") adapts the
chosen one to the scene.
"""
from __future__ import annotations

import numpy as np

from services.core.gripper import GRIPPER, Gripper2F85
from services.vision.known.database import StoredGrasp
from services.vision.known.model import ObjectModel

#: Room an axis grasp needs between each finger pad and the object, to get the fingers around it (m) [choice].
OPENING_MARGIN_M = 0.01


def axis_grasps(model: ObjectModel, gripper: Gripper2F85 = GRIPPER) -> tuple[StoredGrasp, ...]:
    """The model's principal-axis grasps (see the module), in the object frame O."""
    points = model.points_obj
    centre = points.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((points - centre).T))
    axes = [v * (1 if v @ [0, 0, 1] >= 0 else -1) for v in vectors.T]       # signs: towards +z where possible
    if np.linalg.det(np.column_stack(axes)) < 0:
        axes[0] = -axes[0]
    offsets = [(points - centre) @ a for a in axes]
    found = []
    for k, axis in enumerate(axes):
        for sign in (1.0, -1.0):
            face = sign * axis                       # the side the gripper comes from
            others = [j for j in range(3) if j != k]
            spans = [np.ptp(offsets[j]) for j in others]
            close = others[int(np.argmin(spans))]
            width = float(min(spans))                 # what the fingers close across
            if width + 2 * OPENING_MARGIN_M > gripper.stroke_m:
                continue
            z_G = -face                              # approach: into the face
            x_G = axes[close]
            T = np.eye(4)
            T[:3, :3] = np.column_stack([x_G, np.cross(z_G, x_G), z_G])
            face_offset = float((offsets[k] * sign).max())
            # The fingertips d_gd past the face (never past the far face), centred over the middle.
            depth = min(gripper.desired_grasp_depth_m, float(np.ptp(offsets[k])))
            T[:3, 3] = centre + face * (face_offset - depth + gripper.fingertip_z_m)
            found.append((-(face @ [0, 0, 1]), StoredGrasp(T, width)))
    found.sort(key=lambda pair: pair[0])            # stable: the +z approach first
    return tuple(g for _, g in found)
