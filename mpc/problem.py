"""The MPC's optimisation problem: one IPOPT ``nlpsol`` over N control intervals of the exported surrogate.

Built once per yield table (``build_problem``) with the measured state as parameters, then solved every control
interval (``MPCProblem.solve``) from the shifted previous plan.

Decision variables: the die-velocity changes Δv_0 … Δv_{N−1} (mm/s per interval) and one slack s_k ≥ 0 per
interval. With v_k = v_meas + Δv_0 + … + Δv_k, the surrogate's interval function is chained over the horizon from
the propagated model state and the measured d; each planned interval lasts 1 s, also past the stroke. Cutting
the predicted intervals at the stroke, as the Process does, puts a kink min(1, (stroke − d)/v) into the last
stages, and IPOPT then failed most solves of the last 15 intervals (homogeneous cylinder, λ = 1.28); running the
model on past the stroke (the heights stay > 0: the cylinder's plan ends below 3 of its 4 mm, the bone's below
20 of 22 mm) keeps the problem smooth, and the only plan it changes is that of the last intervals, which
no longer matter.

    minimise   Σ_k w_band·((σ_k + δ − σ_goal)/2)²          keep σ in the ±2 MPa band (cost 1 at its edge)
             + w_dv·Σ_k (Δv_k/Δv_max)²                     press wear
             − w_progress·(d_N − d_0)/(N·v_0)              die progress, in initial-velocity intervals
             + ρ·Σ_k s_k                                    exact penalty of the soft stress limit
    subject to |Δv_k| ≤ Δv_max,  v_k ≥ v_min,  σ_k + δ − s_k ≤ σ_max,  s_k ≥ 0

σ_k = the model's σ with its table times ``scale`` (the estimate of λ_global, or 1 on the true table) and δ a
measured stress offset (0 for the MPC that sees no σ). The L1 penalty ρ is exact: above the constraint's
Lagrange multiplier the optimum keeps σ ≤ σ_max whenever it can, and when it cannot (a sudden hardening the
press limit cannot outrun) the slack keeps the problem feasible instead of failing the solve.

Why N = 15 by default: σ follows the strain rate at once (σ ∝ ε̇^m, m ≈ 0.5), so the horizon is set by the press
limit, not by the material: a ramp of the die velocity between its start value and its fastest useful value
(cylinder 0.0052 → ≈ 0.05 mm/s at ±3e-3 mm/s per interval, bone 0.0286 → ≈ 0.1 at ±5e-3) takes 13 … 15
intervals, and the plan must see the end of a ramp to slow down in time (softening ending, the bone's shaft
contact). Longer horizons add solve time linearly and changed nothing measurable on the homogeneous cylinder.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from forgerl.errors import InputError
from forgerl.interrupts import raise_if_interrupted
from forgerl.process import GOAL_STRESS_MPA, Geometry


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the MPC problem (module docstring).

    :param horizon: N, control intervals planned ahead (≥ 1).
    :param velocity_change_limit_mm_s: Δv_max (mm/s per interval, > 0); None: the geometry's press limit.
    :param min_velocity_mm_s: v_min (mm/s, > 0): the press never stops or reverses.
    :param goal_mpa: σ_goal (MPa).
    :param stress_limit_mpa: σ_max of the soft constraint (MPa), the top of the ±2 MPa band.
    :param band_weight: w_band.
    :param velocity_change_weight: w_dv.
    :param progress_weight: w_progress; it shifts the stationary σ about 0.2 … 0.6 MPa above σ_goal per unit.
    :param slack_penalty: ρ, per MPa above σ_max (exact penalty).
    :param max_iterations: IPOPT iteration limit; a solve that hits it counts as failed (the plan falls back).
    :param max_solve_s: IPOPT wall-time limit per solve (s), below the 1 s control interval.
    :param exact_network: put the whole network into the NLP instead of freezing its heads (``MPCProblem``).
    :param passes: solves per control step with frozen heads, each at the heads of the previous plan (≥ 1).
    """

    horizon: int = 15
    velocity_change_limit_mm_s: float | None = None
    min_velocity_mm_s: float = 1e-4
    goal_mpa: float = GOAL_STRESS_MPA
    stress_limit_mpa: float = GOAL_STRESS_MPA + 2.0
    band_weight: float = 1.0
    velocity_change_weight: float = 0.05
    progress_weight: float = 1.0
    slack_penalty: float = 100.0
    max_iterations: int = 100
    max_solve_s: float = 0.8
    exact_network: bool = False
    passes: int = 2

    def __post_init__(self) -> None:
        for name in ("horizon", "passes", "max_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise InputError(f"MPC {name} {value!r} is not allowed; it must be an integer ≥ 1")
        positive = ["min_velocity_mm_s", "goal_mpa", "stress_limit_mpa", "max_solve_s"]
        if self.velocity_change_limit_mm_s is not None:
            positive.append("velocity_change_limit_mm_s")
        weights = ["band_weight", "velocity_change_weight", "progress_weight", "slack_penalty"]
        for names, zero_allowed in ((positive, False), (weights, True)):
            for name in names:
                _check_number(name, getattr(self, name), zero_allowed)

    def limit(self, geometry: Geometry) -> float:
        """Δv_max (mm/s) on this geometry; a setting above the press limit is an InputError (the press would
        clip the plan, so the model would plan velocities it never gets)."""
        if self.velocity_change_limit_mm_s is None:
            return geometry.max_velocity_change_mm_s
        if self.velocity_change_limit_mm_s > geometry.max_velocity_change_mm_s:
            raise InputError(
                f"MPC velocity_change_limit_mm_s {self.velocity_change_limit_mm_s} is above the {geometry.name}'s "
                f"press limit {geometry.max_velocity_change_mm_s}"
            )
        return float(self.velocity_change_limit_mm_s)


def _check_number(name: str, value: float, zero_allowed: bool) -> None:
    """InputError unless ``value`` is a finite number > 0 (≥ 0 where ``zero_allowed``: a weight may be off)."""
    bound = "≥ 0" if zero_allowed else "> 0"
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (value >= 0.0 if zero_allowed else value > 0.0)
    if not ok:
        raise InputError(f"MPC {name} {value!r} is not allowed; it must be a finite number {bound}")


@dataclass(frozen=True)
class Solution:
    """One solve: the plan, whether IPOPT succeeded, and its wall time.

    :param plan: (N,) Δv (mm/s) per interval of the horizon.
    :param success: IPOPT reported success.
    :param solve_time_s: wall time of the call (s).
    :param sigma_mpa: (N,) predicted σ (MPa, offset included) along the plan.
    """

    plan: np.ndarray
    success: bool
    solve_time_s: float
    sigma_mpa: np.ndarray


class MPCProblem:
    """The NLP of the module docstring, built once for one surrogate and one yield table.

    Two ways to put the network into the NLP (``MPCSettings.exact_network``):

    - exact: the exported interval function (``forgerl.surrogate.export.interval_function``) chained N times,
      network and table together; IPOPT differentiates the whole tanh MLP twice per stage;
    - frozen heads (default): the grey-box's network gives, per interval, the strain ratios, stress factors
      and force weights from the die position and velocity alone (``forgerl.surrogate.model.grey_heads``);
      they are evaluated (NumPy) along the plan and passed as parameters, and the NLP holds only the part
      that carries the surface and the plastic strain (``grey_outputs``: the table lookups). ``passes`` solves
      re-evaluate the heads at the previous pass's plan, so the last plan is that of the full model at its
      own heads. On the FE cylinder the exact form took a median 130 ms per solve (Hessian of 15 MLPs,
      ≈ 70 % of it), beyond the 50 ms goal.

    :param surrogate: a grey-box ``forgerl.surrogate.artifact.Surrogate``.
    :param table: (801, 81) yield table the model reads (times the ``scale`` parameter).
    :param geometry: the press set-up (initial velocity, press limit).
    :param settings: the problem's settings.
    """

    def __init__(self, surrogate: Any, table: np.ndarray, geometry: Geometry, settings: MPCSettings) -> None:
        import casadi

        from forgerl.surrogate.export import interval_function

        self.settings = settings
        self.geometry = geometry
        self.surrogate = surrogate
        self.interval = interval_function(surrogate, table)
        self.limit = settings.limit(geometry)
        structure = surrogate.structure
        n = settings.horizon
        dv = casadi.SX.sym("dv", n)
        slack = casadi.SX.sym("slack", n)
        state = casadi.SX.sym("state", structure.state_size)
        d0, v0, scale, offset = (casadi.SX.sym(name) for name in ("d0", "v0", "scale", "offset"))
        heads = casadi.SX.sym("heads", _head_rows(structure), n if not settings.exact_network else 0)
        stage = self._exact_stage if settings.exact_network else _frozen_stage(surrogate, table)
        velocities, sigmas = [], []
        x, d, v = state, d0, v0
        for k in range(n):
            v_prev, v = v, v + dv[k]
            x, sigma = stage(x, d, v, v_prev, scale, heads[:, k] if heads.shape[1] else None)
            d = d + v
            velocities.append(v)
            sigmas.append(sigma + offset)
        sigma_all = casadi.vertcat(*sigmas)
        s = settings
        objective = (
            s.band_weight * casadi.sumsqr((sigma_all - s.goal_mpa) / 2.0)
            + s.velocity_change_weight * casadi.sumsqr(dv / self.limit)
            - s.progress_weight * (d - d0) / (n * geometry.initial_velocity_mm_s)
            + s.slack_penalty * casadi.sum1(slack)
        )
        constraints = casadi.vertcat(casadi.vertcat(*velocities), sigma_all - slack)
        parameters = casadi.vertcat(state, d0, v0, scale, offset, casadi.vec(heads))
        self._solver = casadi.nlpsol(
            "mpc",
            "ipopt",
            {"x": casadi.vertcat(dv, slack), "p": parameters, "f": objective, "g": constraints},
            {
                "print_time": False,
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.max_iter": s.max_iterations,
                "ipopt.max_wall_time": s.max_solve_s,
                # The table is bilinear, so σ's gradient jumps at grid lines; IPOPT then creeps near the optimum
                # (100 iterations on a few percent of the solves at tol 1e-6). A plan within 1e-4 of the
                # optimum is as good for the press (Δv to 1e-7 mm/s).
                "ipopt.tol": 1e-4,
                "ipopt.acceptable_tol": 1e-2,
                "ipopt.acceptable_iter": 3,
                # Warm starts begin close to the optimum, where the monotone barrier update wastes its first
                # iterations at a large μ: with it 1 … 2 % of the solves hit 100 iterations (homogeneous
                # cylinder, λ 0.95 … 1.28), with the adaptive one none, at a third of the median time.
                "ipopt.mu_strategy": "adaptive",
                # Problem scaling: Δv is O(1e-3) mm/s, σ O(60) MPa; IPOPT's gradient scaling handles it.
                "ipopt.nlp_scaling_method": "gradient-based",
            },
        )
        self._predict = casadi.Function("predict", [casadi.vertcat(dv, slack), parameters], [sigma_all])
        self._lbx = np.concatenate([np.full(n, -self.limit), np.zeros(n)])
        self._ubx = np.concatenate([np.full(n, self.limit), np.full(n, np.inf)])
        self._lbg = np.concatenate([np.full(n, s.min_velocity_mm_s), np.full(n, -np.inf)])
        self._ubg = np.concatenate([np.full(n, np.inf), np.full(n, s.stress_limit_mpa)])

    def _exact_stage(self, x: Any, d: Any, v: Any, v_prev: Any, scale: Any, heads: Any) -> tuple[Any, Any]:
        next_state, _, sigma, _ = self.interval(x, d, v, 1.0, v_prev, scale)
        return next_state, sigma

    def _heads_along(self, plan: np.ndarray, displacement_mm: float, velocity_mm_s: float) -> np.ndarray:
        """The network's heads (rows) of each planned interval (columns), column-major for the parameters."""
        if self.settings.exact_network:
            return np.zeros(0)
        from forgerl.surrogate import model as M
        from forgerl.surrogate.ops import NumpyOps

        v = velocity_mm_s + np.cumsum(plan)
        d = displacement_mm + np.concatenate([[0.0], np.cumsum(v)[:-1]])
        s = self.surrogate.structure
        v_prev = np.concatenate([[velocity_mm_s], v[:-1]])
        kin = M.interval_kinematics(s, NumpyOps, d[None], v[None], np.ones((1, v.size)), v_prev[None])
        heads = M.grey_heads(s, NumpyOps, self.surrogate.weights, kin)
        stacked = np.vstack([heads["ratios"], heads["stress_factors"], heads["force_weights"]])
        return stacked.ravel(order="F")

    def solve(
        self, state: np.ndarray, displacement_mm: float, velocity_mm_s: float, scale: float, offset_mpa: float,
        guess: np.ndarray,
    ) -> Solution:
        """Plan from the measured state; ``guess`` is the (N,) Δv plan to start from (the shifted previous one).

        A solve that IPOPT does not report as successful, or that raises, returns ``success=False`` (the caller
        falls back to the shifted plan); it never raises. The wall time covers every pass.
        """
        n = self.settings.horizon
        measured = np.concatenate([np.asarray(state, dtype=np.float64).ravel(),
                                   [displacement_mm, velocity_mm_s, scale, offset_mpa]])
        plan = np.clip(guess, -self.limit, self.limit)
        passes = 1 if self.settings.exact_network else self.settings.passes
        start = time.perf_counter()
        for _ in range(passes):
            p = np.concatenate([measured, self._heads_along(plan, displacement_mm, velocity_mm_s)])
            plan, success = self._solve_once(p, plan)
            if not success:
                break
        elapsed = time.perf_counter() - start
        if not success:
            plan = np.clip(guess, -self.limit, self.limit)
        p = np.concatenate([measured, self._heads_along(plan, displacement_mm, velocity_mm_s)])
        sigma = np.asarray(self._predict(np.concatenate([plan, np.zeros(n)]), p).full()).ravel()
        return Solution(plan, success, elapsed, sigma)

    def _solve_once(self, p: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, bool]:
        n = self.settings.horizon
        x0 = np.concatenate([plan, np.zeros(n)])
        try:
            result = self._solver(x0=x0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
            success = bool(self._solver.stats()["success"])
            x = np.asarray(result["x"].full()).ravel()[:n]
        except RuntimeError:  # CasADi raises on NaN in the model or an IPOPT error: fall back, never crash
            raise_if_interrupted()  # ... unless the error is a Ctrl-C / SIGTERM that CasADi converted
            return plan, False
        raise_if_interrupted()
        if not np.all(np.isfinite(x)):
            return plan, False
        return x, success


def _head_rows(structure: Any) -> int:
    """Rows of the grey-box heads: one strain ratio per state row, one stress factor per group, one force
    weight per force point."""
    return structure.state_size + len(structure.groups) + structure.force_points


def _frozen_stage(surrogate: Any, table: np.ndarray) -> Any:
    """One planned interval with the heads as parameters (``MPCProblem``): the grey-box outputs on the table."""
    from forgerl.surrogate import model as M
    from forgerl.surrogate.ops import CasadiOps
    from forgerl.surrogate.tables import casadi_lookup

    s = surrogate.structure
    ops = CasadiOps()
    table_lookup = casadi_lookup(table)
    n, g = s.state_size, len(s.groups)

    def stage(x: Any, d: Any, v: Any, v_prev: Any, scale: Any, heads: Any) -> tuple[Any, Any]:
        kin = M.interval_kinematics(s, ops, d, v, 1.0, v_prev)
        named = {"ratios": heads[0:n], "stress_factors": heads[n : n + g], "force_weights": heads[n + g :]}
        next_state, groups, _ = M.grey_outputs(s, ops, x, named, kin, 1.0,
                                               lambda e, r: scale * table_lookup(e, r))
        return next_state, M.governing_stress(ops, groups)

    return stage


def shifted(plan: np.ndarray) -> np.ndarray:
    """The previous plan one interval on: drop the applied change, hold the velocity at the end (Δv = 0)."""
    return np.append(plan[1:], 0.0)


