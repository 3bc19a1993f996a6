"""The orchestrator service: ``orchestrator/task`` runs the workflow; ``confirm`` and ``cancel``
are served on their own workers, so they reach a task while it runs."""
from __future__ import annotations

import time

from pydantic import Field

from schemas import keys
from schemas.errors import Busy
from schemas.orchestrator import CancelReply, CancelRequest, ConfirmReply, ConfirmRequest, TaskReply, TaskRequest, WorkflowEvent
from services.common.config import ServiceConfig
from services.common.frames import FrameTrust
from services.common.service import Service, query_deadline
from services.orchestrator.remote import Remote
from services.orchestrator.workflow import Timeouts, Workflow


class OrchestratorConfig(ServiceConfig):
    timeouts: Timeouts = Field(default_factory=Timeouts)
    """Longest each stage of a task may take (s), e.g. ``--set timeouts.execute_s=120``."""
    frame_trust: FrameTrust = Field(default_factory=FrameTrust)
    """Which camera frames a task believes: their source and age (services/common/frames.py)."""


class Orchestrator:
    def __init__(self, service: Service, config: OrchestratorConfig) -> None:
        self.service = service
        self.config = config
        self.workflow: Workflow | None = None
        self._events = service.publisher(keys.ORCHESTRATOR_EVENTS)
        service.query(keys.ORCHESTRATOR_TASK, self.task, exclusive=True)  # a second task: busy at once
        service.query(keys.ORCHESTRATOR_CONFIRM, self.confirm)
        service.query(keys.ORCHESTRATOR_CANCEL, self.cancel)
        service.after_start(self._connect)
        service.before_close(self._disconnect)

    def _connect(self, service: Service) -> None:
        self.workflow = Workflow(Remote(service.session, self.config.robot), self._publish, self.config.timeouts,
                                 self.config.frame_trust)

    def _publish(self, event: WorkflowEvent) -> None:
        """Every event leaves stamped with the wall clock (a GUI shows, and a benchmark measures, its age)."""
        self._events.put(event.model_copy(update={"stamp_s": time.time()}))

    def _disconnect(self, service: Service) -> None:
        if self.workflow is not None:
            self.workflow.cancel()
            self.workflow.remote.close()

    def task(self, request: TaskRequest) -> TaskReply:
        if self.workflow.current is not None:
            raise Busy(f"task {self.workflow.current.task_id} is running", task_id=self.workflow.current.task_id)
        # The caller's deadline: when it stops waiting, the task stops and the arm with it.
        return self.workflow.run(request, deadline=query_deadline())

    def confirm(self, request: ConfirmRequest) -> ConfirmReply:
        self.workflow.confirm(request.task_id, request.accept)
        return ConfirmReply(task_id=request.task_id)

    def cancel(self, _: CancelRequest) -> CancelReply:
        return CancelReply(cancelled=self.workflow.cancel())


def build(service: Service) -> Orchestrator:
    return Orchestrator(service, service.config)
