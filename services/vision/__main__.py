"""python -m services.vision: segmentation, known-object pose and two-view fusion (ch. 4); so far it answers health only."""
import sys

from services.common.main import service_main

if __name__ == "__main__":
    sys.exit(service_main("vision", "The vision service: segmentation, known-object pose and two-view fusion (ch. 4); so far it answers health only."))
