"""The Controller seam: ``act(history) -> Δv``; fixed profiles, PID, DDPG and MPC all implement it.

What a controller sees is decided by the episode loop (``forgerl.episode.run_episode``), not by trust: a
controller with ``privileged = False`` is handed ``PressMeasurement``s (t, F, v, d, done: what a press
measures), so it cannot read the element stress σ or any Process-internal ``info``; only a controller with
``privileged = True`` (a best-case reference, reported as such) is handed the full ``Measurement``s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from forgerl.process import Geometry, PressMeasurement

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface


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


@runtime_checkable
class SurfaceAware(Protocol):
    """A privileged controller that is given the episode's true surface (the privileged MPC's model table).

    ``forgerl.episode.run_episode`` calls ``see_surface`` right after ``reset`` for a controller that is
    ``privileged`` *and* has it; a controller that is not privileged is never shown the surface, so a press
    controller cannot become surface-aware by adding the method.
    """

    def see_surface(self, surface: FlowStressSurface) -> None:
        """The episode's flow-stress surface (None for a Process that replaces it, e.g. an FE flow curve)."""
        ...


@runtime_checkable
class Diagnosing(Protocol):
    """A controller that reports figures about itself at the end of an episode (the MPC's solve times,
    fallbacks, λ estimates); ``run_episode`` stores them in ``Trajectory.controller_figures``."""

    def diagnostics(self) -> dict[str, Any]:
        """JSON-ready figures of the episode just run."""
        ...
