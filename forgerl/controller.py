"""The Controller seam: ``act(history) -> Δv``; fixed profiles, PID, DDPG and MPC all implement it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from forgerl.process import Geometry, Measurement


class Controller(Protocol):
    """Chooses the die-velocity change for the next control interval."""

    name: str
    privileged: bool
    """True when the controller reads the element stress, which no press can measure."""

    def reset(self, geometry: Geometry) -> None:
        """Prepare for a new episode on this geometry."""
        ...

    def act(self, history: Sequence[Measurement]) -> float:
        """Δv (mm/s) to add to the current die velocity, given every measurement of the episode so far."""
        ...
