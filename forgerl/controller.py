"""The Controller seam: ``act(history) -> Δv``; fixed profiles, PID, DDPG and MPC all implement it.

What a controller sees is decided by the episode loop (``forgerl.episode.run_episode``), not by trust: a
controller with ``privileged = False`` is handed ``PressMeasurement``s (t, F, v, d, done: what a press
measures), so it cannot read the element stress σ or any Process-internal ``info``; only a controller with
``privileged = True`` (a best-case reference, reported as such) is handed the full ``Measurement``s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from forgerl.process import Geometry, PressMeasurement


class Controller(Protocol):
    """Chooses the die-velocity change for the next control interval."""

    name: str
    privileged: bool
    """True when the controller reads the element stress, which no press can measure."""

    def reset(self, geometry: Geometry) -> None:
        """Prepare for a new episode on this geometry."""
        ...

    def act(self, history: Sequence[PressMeasurement]) -> float:
        """Δv (mm/s) to add to the current die velocity, given every measurement of the episode so far
        (``Measurement``s instead for a privileged controller)."""
        ...
