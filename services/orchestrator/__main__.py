"""python -m services.orchestrator: the HitL workflow of Fig. 7.1; so far it answers health only."""
import sys

from services.common.main import service_main

if __name__ == "__main__":
    sys.exit(service_main("orchestrator", "The orchestrator service: the HitL workflow of Fig. 7.1; so far it answers health only."))
