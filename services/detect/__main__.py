"""python -m services.detect: initial grasps and their direction categories (ch. 5); so far it answers health only."""
import sys

from services.common.main import service_main

if __name__ == "__main__":
    sys.exit(service_main("detect", "The detect service: initial grasps and their direction categories (ch. 5); so far it answers health only."))
