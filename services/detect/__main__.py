"""python -m services.detect: the detect service (ch. 5), or offline ``grasps --replay FOLDER --at U,V``."""
import sys

from services.common.main import service_main
from services.detect.wiring import DetectConfig, build

if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "grasps":
        from services.detect.cli import main
        sys.exit(main(sys.argv[1:]))
    sys.exit(service_main("detect", "The detect service: initial grasps and their direction categories (ch. 5).",
                          config_type=DetectConfig, build=build))
