"""Safe behaviour for any control loop: the supervisor and its controlled stop."""

from cjik.safety.supervisor import Supervisor, SupervisorOptions

__all__ = ["Supervisor", "SupervisorOptions"]
