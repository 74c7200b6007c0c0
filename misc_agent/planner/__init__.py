"""The MISC planner, pure and deterministic: ``Planner.step(observation, grid, others, failed)``
-> ``Decision``; its rules and their specification are in ``planner.py``."""

from misc_agent.planner.decision import Decision
from misc_agent.planner.neighbourhood import contacts_off_grid
from misc_agent.planner.others import Others
from misc_agent.planner.planner import POLICIES, Planner

__all__ = ["POLICIES", "Decision", "Others", "Planner", "contacts_off_grid"]
