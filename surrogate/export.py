"""The trained surrogate as a ``casadi.Function`` of native CasADi operations (no callback into torch).

``interval_function(surrogate, table)`` rebuilds one control interval of the model — the same function as
``forgerl.surrogate.model.step``, evaluated with ``forgerl.surrogate.ops.CasadiOps`` — with the episode's
yield table as a CasADi linear interpolant, so IPOPT gets exact first derivatives (and the Hessian CasADi
derives from them):

    (state[S], d0, v, dt, v_prev, scale) -> (next_state[S], group_stress[G], sigma, force)

``v_prev`` is the die velocity of the interval before (the geometry's initial velocity at reset).

``scale`` multiplies the table: the MPC that does not see the surface passes the base material model's table
(λ_global = 1, no roughness) and its online estimate of λ_global; the privileged MPC passes the true table
and 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from forgerl.surrogate import model as M
from forgerl.surrogate.artifact import Surrogate
from forgerl.surrogate.ops import CasadiOps
from forgerl.surrogate.tables import LOG10_RATE_GRID, casadi_lookup


def interval_function(surrogate: Surrogate, table: np.ndarray, name: str = "surrogate_interval") -> Any:
    """The model's interval as a ``casadi.Function`` (module docstring); ``table`` is (801, 81) or flattened."""
    import casadi

    s = surrogate.structure
    ops = CasadiOps()
    state = casadi.SX.sym("state", s.state_size)
    d0, v, dt, v_prev, scale = (casadi.SX.sym(n) for n in ("d0", "v", "dt", "v_prev", "scale"))
    table_lookup = casadi_lookup(np.asarray(table).reshape(-1, LOG10_RATE_GRID.size))

    def lookup(plastic_strain: Any, log10_rate: Any) -> Any:
        return scale * table_lookup(plastic_strain, log10_rate)

    kin = M.interval_kinematics(s, ops, d0, v, dt, v_prev)
    next_state, groups, force = M.step(s, ops, surrogate.weights, state, kin, dt, lookup)
    sigma = M.governing_stress(ops, groups)
    return casadi.Function(
        name,
        [state, d0, v, dt, v_prev, scale],
        [next_state, groups, sigma, force],
        ["state", "d0", "v", "dt", "v_prev", "scale"],
        ["next_state", "group_stress", "sigma", "force"],
    )
