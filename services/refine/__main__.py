"""python -m services.refine: grasp quality (ch. 3) and, later, grasp refinement (ch. 6)."""
import sys

from services.common.main import service_main
from services.refine.wiring import RefineConfig, build

if __name__ == "__main__":
    sys.exit(service_main("refine", "The refine service: grasp quality (ch. 3) and grasp refinement (ch. 6).",
                          config_type=RefineConfig, build=build))
