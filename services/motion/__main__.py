"""python -m services.motion: grasp execution and assisted velocity control (ch. 7); so far it answers health only."""
import sys

from services.common.main import service_main

if __name__ == "__main__":
    sys.exit(service_main("motion", "The motion service: grasp execution and assisted velocity control (ch. 7); so far it answers health only."))
