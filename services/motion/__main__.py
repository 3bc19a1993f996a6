"""python -m services.motion: grasp execution, view poses and stop (ch. 7) over the arm driver keys."""
import sys

from services.common.main import service_main
from services.motion.wiring import MotionConfig, build

if __name__ == "__main__":
    sys.exit(service_main("motion", "The motion service: grasp execution, view poses, stop (ch. 7).",
                          config_type=MotionConfig, build=build))
