"""Known objects (dissertation sec. 4.3): a database of point-cloud models and stored grasps, and
their 6-DoF pose from a burst of RGB-D frames by point-pair-feature matching, burst voting and ICP.

``python -m services.vision.known add|list|remove`` manages the database (see ``__main__``).
"""
from services.vision.known.database import KnownObject, ObjectDatabase, StoredGrasp, default_root, parse_grasps
from services.vision.known.model import (KnownObjectError, ObjectModel, model_from_cloud, model_from_mesh,
                                         read_cloud, read_mesh)
from services.vision.known.pose import AcceptLimits, KnownObjectLocator, LocateResult

__all__ = ["AcceptLimits", "KnownObject", "KnownObjectError", "KnownObjectLocator", "LocateResult", "ObjectDatabase", "ObjectModel",
           "StoredGrasp", "default_root", "model_from_cloud", "model_from_mesh", "parse_grasps", "read_cloud",
           "read_mesh"]
