"""python -m services.orchestrator: the HitL workflow of Fig. 7.1 (orchestrator/task, confirm, cancel, events)."""
import sys

from services.common.main import service_main
from services.orchestrator.wiring import OrchestratorConfig, build

if __name__ == "__main__":
    sys.exit(service_main("orchestrator", "The orchestrator: the HitL workflow of Fig. 7.1.",
                          config_type=OrchestratorConfig, build=build))
