"""Instance segmentation from RGB-D (sec. 4.2): a backend interface and a model-free default.

    from services.vision.segmentation import make_segmenter
    instances = make_segmenter().segment(frame)      # frame: services.core.frames.RGBD

Each :class:`Instance` carries a mask, a class name, a confidence and a bounding box. The default
backend (``model_free``) needs no weights: geometry and colour cut the image into objects, and a
shape classifier names them (``shape_classes.py``). The ``learned`` backend (``learned.py``) is a
click-prompted network trained on generated scenes (``train.py``, ``make train``); its weights ship
in ``weights/``.
"""
from services.vision.segmentation.base import (BACKENDS, DEFAULT_BACKEND, Instance, Segmenter, WeightsError, bbox_of,
                                               make_segmenter, register_backend)

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "Instance", "Segmenter", "WeightsError", "bbox_of", "make_segmenter",
           "register_backend"]
