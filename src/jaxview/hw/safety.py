"""The safety supervisor: what the drone may do this tick. Pure logic, tested alone.

Anything that commands hardware fails safe: hover, then land.
* mocap pose older than ``stale_hover_s``: hover (rc 0 0 0 0);
* older than ``stale_land_s``, or the drone stopped answering, or the
  operator asked: land;
* a non-finite or held planner command: hover;
* landing is final for the run.
"""

from __future__ import annotations

import dataclasses
import enum


class Action(enum.Enum):
    TRACK = "track"
    HOVER = "hover"
    LAND = "land"


@dataclasses.dataclass
class Supervisor:
    stale_hover_s: float = 0.15
    stale_land_s: float = 1.0
    landed: bool = False
    reason: str = ""

    def decide(
        self, pose_age_s: float | None, command_ok: bool, drone_ok: bool, land_requested: bool = False
    ) -> Action:
        """The action for this tick; ``pose_age_s`` None means no pose ever arrived."""
        if self.landed:
            return Action.LAND
        why = None
        if land_requested:
            why = "operator asked to land"
        elif not drone_ok:
            why = "the drone stopped answering"
        elif pose_age_s is None or pose_age_s > self.stale_land_s:
            why = "no motion-capture pose" if pose_age_s is None else f"mocap pose {pose_age_s:.2f} s old"
        if why is not None:
            self.landed, self.reason = True, why
            return Action.LAND
        if pose_age_s > self.stale_hover_s:
            self.reason = f"mocap pose {pose_age_s:.2f} s old: hovering"
            return Action.HOVER
        if not command_ok:
            self.reason = "planner command not usable: hovering"
            return Action.HOVER
        self.reason = ""
        return Action.TRACK
