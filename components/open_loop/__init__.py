"""Open-loop driver: drives a route of waypoints from a known start by dead reckoning of its own commands
(no sensors), the baseline every navigation stack must beat."""

from components.open_loop.component import OpenLoopDriver, OpenLoopParams
from components.open_loop.plan import DeadReckoner, LegPlanner

__all__ = ["DeadReckoner", "LegPlanner", "OpenLoopDriver", "OpenLoopParams"]
