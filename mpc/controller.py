"""The MPC controllers (the Controller seam): ``mpc`` on measured signals only, ``privileged-mpc`` on the truth.

- ``MPC`` (registry name ``mpc``) is handed ``PressMeasurement``s (t, F, v, d) like every press controller. It
  propagates the grey-box model state from the measured die history and estimates λ_global online from the
  measured force (``forgerl.mpc.estimator``), then plans on the base material model's table (λ = 1, no
  roughness) times λ̂. The problem is compiled once per geometry and settings and reused across episodes.
- ``PrivilegedMPC`` (``privileged-mpc``) is given the episode's true surface (``see_surface``, the hook
  ``forgerl.episode.run_episode`` calls for privileged controllers only) and reads σ: it plans on the true table
  and corrects the model's σ by the last measured offset (offset-free MPC). No press can run it; it is the bound
  the others are measured against and is flagged ``privileged`` everywhere.

Both fall back to the shifted previous plan when a solve fails (counted, never an exception) and record every
solve's wall time, reported by ``diagnostics()`` (``forgerl.rl.metrics`` turns them into figures).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forgerl.errors import InputError
from forgerl.mpc.estimator import ESTIMATION_START_STRAIN, SCALE_WINDOW, ModelTracker, ScaleEstimator, check_window
from forgerl.mpc.problem import MPCProblem, MPCSettings, shifted
from forgerl.process import Geometry, Measurement, PressMeasurement

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface
    from forgerl.surrogate.artifact import Surrogate

_PROBLEMS: dict[tuple[Any, ...], MPCProblem] = {}
"""Compiled problems by (model, geometry, settings, table), so an evaluation compiles the base-table problem of
the non-privileged MPC once; the privileged one's key holds its surface, one compile per episode."""

_CACHE_SIZE = 8


def _problem(key: tuple[Any, ...], surrogate: Surrogate, table: np.ndarray, geometry: Geometry,
             settings: MPCSettings) -> MPCProblem:
    if key not in _PROBLEMS:
        if len(_PROBLEMS) >= _CACHE_SIZE:
            _PROBLEMS.pop(next(iter(_PROBLEMS)))
        _PROBLEMS[key] = MPCProblem(surrogate, table, geometry, settings)
    return _PROBLEMS[key]


class MPC:
    """Nonlinear MPC on the grey-box surrogate from measured signals only (module docstring).

    :param model: surrogate file or ``train-surrogate`` run folder; None: the shipped model of the geometry.
    :param horizon: N, intervals planned ahead (``forgerl.mpc.problem``).
    :param velocity_change_limit_mm_s: |Δv| per interval (mm/s); None: the press limit.
    :param min_velocity_mm_s: lowest planned die velocity (mm/s, > 0).
    :param goal_mpa: σ goal (MPa).
    :param stress_limit_mpa: soft upper limit of σ (MPa).
    :param progress_weight: weight of the die progress in the objective.
    :param velocity_change_weight: weight of Δv² in the objective.
    :param max_iterations: IPOPT iterations per solve.
    :param max_solve_s: IPOPT wall-time limit per solve (s).
    :param exact_network: the whole network inside the NLP (slower) instead of its frozen heads.
    :param passes: solves per step with frozen heads (``forgerl.mpc.problem.MPCProblem``).
    :param scale_window: intervals in the λ_global fit (``forgerl.mpc.estimator``); None:
        ``forgerl.mpc.estimator.SCALE_WINDOW``.
    """

    privileged = False

    def __init__(
        self,
        model: str | None = None,
        horizon: int = MPCSettings.horizon,
        velocity_change_limit_mm_s: float | None = None,
        min_velocity_mm_s: float = MPCSettings.min_velocity_mm_s,
        goal_mpa: float = MPCSettings.goal_mpa,
        stress_limit_mpa: float = MPCSettings.stress_limit_mpa,
        progress_weight: float = MPCSettings.progress_weight,
        velocity_change_weight: float = MPCSettings.velocity_change_weight,
        max_iterations: int = MPCSettings.max_iterations,
        max_solve_s: float = MPCSettings.max_solve_s,
        exact_network: bool = MPCSettings.exact_network,
        passes: int = MPCSettings.passes,
        scale_window: int | None = None,
    ) -> None:
        self.name = "privileged-mpc" if self.privileged else "mpc"
        if model is not None and model != "shipped" and not Path(model).exists():
            # Checked here, before any episode starts; the geometry is checked when the model is loaded (reset).
            raise InputError(f"no surrogate at {model} (a model file or a train-surrogate run folder is expected)")
        check_window(scale_window, "MPC scale_window")
        self.model = model
        self.scale_window = scale_window
        self.settings = MPCSettings(
            horizon=horizon,
            velocity_change_limit_mm_s=velocity_change_limit_mm_s,
            min_velocity_mm_s=min_velocity_mm_s,
            goal_mpa=goal_mpa,
            stress_limit_mpa=stress_limit_mpa,
            progress_weight=progress_weight,
            velocity_change_weight=velocity_change_weight,
            max_iterations=max_iterations,
            max_solve_s=max_solve_s,
            exact_network=exact_network,
            passes=passes,
        )
        self._geometry: Geometry | None = None
        self._surrogate: Surrogate | None = None
        self._problem: MPCProblem | None = None
        self._tracker: ModelTracker | None = None

    # -- episode set-up ------------------------------------------------------------------------------------

    def reset(self, geometry: Geometry) -> None:
        from forgerl.material.surface import base_surface
        from forgerl.surrogate.artifact import resolve
        from forgerl.surrogate.tables import yield_table

        self.settings.limit(geometry)
        surrogate = resolve(self.model, geometry.name)
        if surrogate.family != "grey":
            raise InputError(
                f"the MPC needs a grey-box surrogate (its state follows the measured die history); "
                f"{self.model or 'the shipped model'} is {surrogate.family}-box"
            )
        self._geometry, self._surrogate = geometry, surrogate
        self._plan = np.zeros(self.settings.horizon)
        self._seen = 1
        window = self.scale_window if self.scale_window is not None else SCALE_WINDOW
        self._estimator = ScaleEstimator(window)
        self._offset_mpa = 0.0
        self._solve_times_s: list[float] = []
        self._fallbacks = 0
        self._estimates: list[float] = []
        if not self.privileged:
            key = (str(self.model), geometry.name, self.settings, "base")
            self._use(_problem(key, surrogate, yield_table(base_surface(geometry.surface_strain_max, 1.0)),
                               geometry, self.settings))

    def _use(self, problem: MPCProblem) -> None:
        assert self._surrogate is not None
        self._problem = problem
        self._tracker = ModelTracker(problem.interval, self._surrogate.structure.state_size)

    # -- control -----------------------------------------------------------------------------------------

    def act(self, history: Sequence[PressMeasurement] | Sequence[Measurement]) -> float:
        """Δv (mm/s): the first change of the plan from the latest measurement."""
        g, problem = self._geometry, self._problem
        assert g is not None and problem is not None, "reset() first"
        self._absorb(history)
        m = history[-1]
        scale = self._scale()
        guess = shifted(self._plan)
        solution = problem.solve(self._tracker.state, m.displacement_mm, m.die_velocity_mm_s, scale,
                                 self._offset_mpa, guess)
        self._solve_times_s.append(solution.solve_time_s)
        if solution.success:
            self._plan = solution.plan
        else:
            self._fallbacks += 1
            self._plan = guess
        # The fallback plan was made for the previous velocity; the press must still not go below v_min.
        change = max(float(self._plan[0]), self.settings.min_velocity_mm_s - m.die_velocity_mm_s)
        return change

    def _absorb(self, history: Sequence[PressMeasurement] | Sequence[Measurement]) -> None:
        """Propagate the model over the intervals measured since the last call and feed the estimator."""
        assert self._geometry is not None and self._tracker is not None
        for previous, m in zip(history[self._seen - 1 : -1], history[self._seen :], strict=True):
            dt = m.time_s - previous.time_s
            if dt <= 0.0 or m.die_velocity_mm_s <= 0.0:
                continue  # an idle interval (v = 0): the workpiece did not move
            sigma, force = self._tracker.advance(
                previous.displacement_mm, m.die_velocity_mm_s, dt, previous.die_velocity_mm_s, 1.0
            )
            if self._geometry.global_strain(m.displacement_mm) >= ESTIMATION_START_STRAIN:
                self._observe(m, sigma, force)
        self._seen = len(history)

    def _observe(self, m: PressMeasurement | Measurement, model_sigma_mpa: float, unit_force_n: float) -> None:
        """A plastic interval's measurement against the model: the force feeds the λ fit."""
        self._estimator.add(m.force_n, unit_force_n)

    def _scale(self) -> float:
        estimate = self._estimator.estimate
        self._estimates.append(estimate)
        return estimate

    def diagnostics(self) -> dict[str, Any]:
        """Solve wall times (ms), failed solves, and the λ estimate per control step (MPC only)."""
        figures: dict[str, Any] = {
            "solve_times_ms": [1000.0 * t for t in self._solve_times_s],
            "fallbacks": self._fallbacks,
        }
        if not self.privileged:
            figures["scale_estimates"] = list(self._estimates)
        return figures


class PrivilegedMPC(MPC):
    """The MPC given the episode's true surface and σ (module docstring): a bound, not a press controller.
    Arguments as ``MPC``."""

    privileged = True

    def see_surface(self, surface: FlowStressSurface) -> None:
        """The episode's true surface (``forgerl.episode.run_episode`` calls this for privileged controllers)."""
        from forgerl.surrogate.tables import yield_table

        assert self._geometry is not None and self._surrogate is not None, "reset() first"
        key = (str(self.model), self._geometry.name, self.settings, surface.seed, float(surface.global_scale))
        self._use(_problem(key, self._surrogate, yield_table(surface), self._geometry, self.settings))

    def _observe(self, m: PressMeasurement | Measurement, model_sigma_mpa: float, unit_force_n: float) -> None:
        """The measured σ against the model's: the offset the next plan corrects by."""
        self._offset_mpa = float(m.element_stress_mpa) - model_sigma_mpa  # type: ignore[union-attr]

    def _scale(self) -> float:
        return 1.0
