"""The HitL grasping services. Each subpackage is one process: ``python -m services.<name>``."""
import os

# [choice] One OpenMP thread unless the user says otherwise: open3d's parallel loops do not pay on
# our 10k-100k point clouds, and on a machine the services share they wait on each other. Measured
# on 2 cores (two-view fusion with a cached view 0): 0.285 s with one thread against 0.317 s with
# two; with another process busy on one core, 0.329 s against 0.406 s. Set before open3d loads.
os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
