"""The HitL grasping services. Each subpackage is one process: ``python -m services.<name>``."""

__version__ = "0.1.0"
