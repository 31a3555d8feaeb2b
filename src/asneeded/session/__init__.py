"""Sessions: protocols, the runner and its clock, the safety supervisor, the recorder.

Every torque command to every device, simulated or real, passes through one
:class:`~asneeded.session.supervisor.SafetySupervisor`.
"""

from asneeded.session.supervisor import (
    EventKind,
    FaultCause,
    ResetRefusedError,
    SafetySupervisor,
    SupervisorEvent,
    SupervisorLimits,
    SupervisorState,
)

__all__ = [
    "EventKind",
    "FaultCause",
    "ResetRefusedError",
    "SafetySupervisor",
    "SupervisorEvent",
    "SupervisorLimits",
    "SupervisorState",
]
