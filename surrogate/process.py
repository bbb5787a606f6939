"""The surrogate behind the Process seam: one episode (NumPy), many at once (torch), and an SB3 ``VecEnv``.

``SurrogateProcess`` is a drop-in for the FE Process: ``reset(surface)``, ``step(v)`` over one 1 s control
interval with the same interval rule (``forgerl.process.interval_step_ends``: the last interval is cut at the
stroke), ``get_state``/``set_state`` for branching. ``BatchedSurrogate`` steps N episodes, each on its own
surface, in one torch call per interval. Both evaluate the same model function (``forgerl.surrogate.model``)
and agree to round-off.

An interval whose inputs leave the training cloud (die position, log velocity or state beyond the training
range by more than ``OOD_MARGIN`` of its span) is flagged ``out_of_distribution`` in ``info``; the model's
outputs stay finite there (every activation is bounded), so an env can report it and go on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from forgerl.errors import InputError
from forgerl.process import Geometry, Measurement, check_die_velocity, geometry_by_name
from forgerl.surrogate import model as M
from forgerl.surrogate.artifact import Surrogate
from forgerl.surrogate.ops import NumpyOps, TorchOps
from forgerl.surrogate.tables import TABLE_SIZE, numpy_lookup, torch_lookup, yield_table

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface

OOD_MARGIN = 0.05
"""Share of a monitored feature's training span it may exceed before the interval is flagged."""

TORCH_THREADS = 1
"""Torch threads of the batched surrogate: one core per process, so two workers fill the machine's two."""


def interval_length(geometry: Geometry, d0: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dt in s, reaches the stroke) of intervals from d0 (mm) at v (mm/s, > 0): 1 s, or less at the stroke."""
    to_stroke = (geometry.stroke_mm - d0) / v
    return np.minimum(1.0, to_stroke), to_stroke <= 1.0


class _Bounds:
    """The OOD test on monitored features (rows) against the training cloud."""

    def __init__(self, surrogate: Surrogate) -> None:
        span = surrogate.feature_high - surrogate.feature_low
        self.low = (surrogate.feature_low - OOD_MARGIN * span)[:, None]
        self.high = (surrogate.feature_high + OOD_MARGIN * span)[:, None]

    def outside(self, features: np.ndarray) -> np.ndarray:
        return np.any((features < self.low) | (features > self.high), axis=0)


@dataclass
class SurrogateState:
    """Everything an episode of ``SurrogateProcess`` needs to continue (a copy)."""

    model_state: np.ndarray
    time_s: float
    displacement_mm: float
    velocity_mm_s: float
    done: bool
    table: np.ndarray


class SurrogateProcess:
    """One episode at a time on the surrogate (the Process seam).

    :param surrogate: a trained model (``forgerl.surrogate.artifact``).
    :param geometry: must be the model's geometry (default: it).
    """

    def __init__(self, surrogate: Surrogate, geometry: Geometry | None = None) -> None:
        self.geometry = geometry or geometry_by_name(surrogate.geometry)
        if self.geometry.name != surrogate.geometry:
            raise InputError(f"the surrogate was trained for the {surrogate.geometry}, not the {self.geometry.name}")
        self.surrogate = surrogate
        self._bounds = _Bounds(surrogate)
        self._state: SurrogateState | None = None
        self._lookup: M.Lookup | None = None

    def reset(self, surface: FlowStressSurface) -> Measurement:
        """Fresh workpiece at d = 0, v = the geometry's initial velocity, on this surface."""
        s = self.surrogate.structure
        table = yield_table(surface).reshape(1, -1)
        self._state = SurrogateState(M.initial_state(s, 1), 0.0, 0.0, self.geometry.initial_velocity_mm_s, False, table)
        self._lookup = numpy_lookup(table, np.zeros(1, np.int64))
        zeros = {name: 0.0 for name in s.groups}
        return self._measurement(0.0, 0.0, zeros, 0.0, False)

    def step(self, die_velocity_mm_s: float) -> Measurement:
        """One control interval at this die velocity (mm/s, > 0)."""
        check_die_velocity(die_velocity_mm_s)
        st = self._state
        if st is None:
            raise RuntimeError("reset() must be called before step()")
        if st.done:
            raise RuntimeError("the episode is done: the stroke has been reached")
        s = self.surrogate.structure
        v = np.array([[float(die_velocity_mm_s)]])
        d0 = np.array([[st.displacement_mm]])
        dt, at_stroke = interval_length(self.geometry, d0, v)
        kin = M.interval_kinematics(s, NumpyOps, d0, v, dt, np.array([[st.velocity_mm_s]]))
        ood = bool(self._bounds.outside(M.monitored_features(s, NumpyOps, st.model_state, kin))[0])
        weights = self.surrogate.weights
        st.model_state, groups, force = M.step(s, NumpyOps, weights, st.model_state, kin, dt, self._lookup)
        st.time_s += float(dt[0, 0])
        st.displacement_mm = self.geometry.stroke_mm if at_stroke[0, 0] else float(d0[0, 0] + v[0, 0] * dt[0, 0])
        st.velocity_mm_s = float(die_velocity_mm_s)
        st.done = bool(at_stroke[0, 0])
        named = {name: float(groups[i, 0]) for i, name in enumerate(s.groups)}
        return self._measurement(float(force[0, 0]), max(named.values()), named, st.model_state, ood)

    def _measurement(self, force: float, sigma: float, groups: dict[str, float], state: Any, ood: bool) -> Measurement:
        st = self._state
        assert st is not None
        s = self.surrogate.structure
        governing = max(range(len(s.groups)), key=lambda i: groups[s.groups[i]])
        strain = float(np.asarray(state).reshape(-1)[governing]) if s.family == "grey" else math.nan
        return Measurement(
            time_s=st.time_s,
            force_n=force,
            die_velocity_mm_s=st.velocity_mm_s,
            displacement_mm=st.displacement_mm,
            element_stress_mpa=sigma,
            done=st.done,
            info={"group_stress_mpa": groups, "plastic_strain": strain, "out_of_distribution": ood},
        )

    def get_state(self) -> SurrogateState:
        """A copy of the episode's state, for branching."""
        assert self._state is not None, "reset() first"
        st = self._state
        return SurrogateState(st.model_state.copy(), st.time_s, st.displacement_mm, st.velocity_mm_s, st.done, st.table)

    def set_state(self, state: SurrogateState) -> None:
        """Continue from a state of ``get_state`` (copied, so it can be restored again)."""
        self._state = SurrogateState(
            state.model_state.copy(), state.time_s, state.displacement_mm, state.velocity_mm_s, state.done, state.table
        )
        self._lookup = numpy_lookup(state.table, np.zeros(1, np.int64))


@dataclass(frozen=True)
class BatchStep:
    """One interval of every episode of a batch (arrays of shape (N,)).

    :param time_s: process time at the interval's end (s).
    :param force_n: interval-average force (N).
    :param displacement_mm: die displacement at the end (mm).
    :param sigma_mpa: the measured stress σ (MPa), the largest group stress.
    :param group_stress_mpa: (G, N) group stresses (MPa).
    :param done: the stroke was reached.
    :param out_of_distribution: the interval left the training cloud.
    """

    time_s: np.ndarray
    force_n: np.ndarray
    displacement_mm: np.ndarray
    sigma_mpa: np.ndarray
    group_stress_mpa: np.ndarray
    done: np.ndarray
    out_of_distribution: np.ndarray


class BatchedSurrogate:
    """N episodes of the surrogate stepped together in torch (float64, inference mode).

    :param surrogate: a trained model.
    :param n: number of episodes.
    """

    def __init__(self, surrogate: Surrogate, n: int) -> None:
        if n <= 0:
            raise InputError(f"a batch needs ≥ 1 episode, got {n}")
        torch.set_num_threads(TORCH_THREADS)
        self.surrogate = surrogate
        self.geometry = geometry_by_name(surrogate.geometry)
        self.n = n
        self._weights = {k: torch.as_tensor(v) for k, v in surrogate.weights.items()}
        self._bounds = _Bounds(surrogate)
        s = surrogate.structure
        self.tables = torch.zeros((n, TABLE_SIZE), dtype=torch.float64)
        self._rows = torch.arange(n)
        self.state = torch.zeros((s.state_size, n), dtype=torch.float64)
        self.time_s = np.zeros(n)
        self.displacement_mm = np.zeros(n)
        self.velocity_mm_s = np.full(n, self.geometry.initial_velocity_mm_s)
        self.done = np.zeros(n, dtype=bool)

    def reset(self, index: np.ndarray | list[int], tables: np.ndarray) -> None:
        """Start fresh episodes in these slots on these (len(index), TABLE_SIZE) yield tables."""
        index = np.asarray(index, dtype=np.int64)
        with torch.inference_mode():  # the batch's tensors are inference tensors from the first step on
            self.tables[index] = torch.as_tensor(np.asarray(tables).reshape(index.size, -1))
            self.state[:, index] = 0.0
        self.time_s[index] = 0.0
        self.displacement_mm[index] = 0.0
        self.velocity_mm_s[index] = self.geometry.initial_velocity_mm_s
        self.done[index] = False

    def step(self, die_velocity_mm_s: np.ndarray, active: np.ndarray | None = None) -> BatchStep:
        """One interval of every active episode at these velocities (mm/s, > 0).

        Episodes already done, or not ``active`` (a mask; default all), keep their state; pass any positive
        velocity for them and ignore their σ and F in the result (``time_s``, ``displacement_mm`` and ``done``
        stay theirs).
        """
        v = np.asarray(die_velocity_mm_s, dtype=np.float64).reshape(self.n)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise InputError(f"die velocity of episode {bad} is {float(v[bad])}; velocities must be finite numbers > 0")
        if np.any(v <= 0.0):
            bad = int(np.flatnonzero(v <= 0.0)[0])
            raise InputError(f"die velocity of episode {bad} is {float(v[bad])} mm/s; it must be > 0")
        s = self.surrogate.structure
        dt, at_stroke = interval_length(self.geometry, self.displacement_mm, v)
        with torch.inference_mode():
            d0_t = torch.as_tensor(self.displacement_mm)[None]
            v_t, dt_t = torch.as_tensor(v)[None], torch.as_tensor(dt)[None]
            kin = M.interval_kinematics(s, TorchOps, d0_t, v_t, dt_t, torch.as_tensor(self.velocity_mm_s)[None])
            features = M.monitored_features(s, TorchOps, self.state, kin).numpy()
            lookup = torch_lookup(self.tables, self._rows)
            new_state, groups, force = M.step(s, TorchOps, self._weights, self.state, kin, dt_t, lookup)
            live_np = ~self.done if active is None else ~self.done & np.asarray(active, dtype=bool)
            self.state = torch.where(torch.as_tensor(live_np)[None], new_state, self.state)
        self.time_s = np.where(live_np, self.time_s + dt, self.time_s)
        self.displacement_mm = np.where(
            live_np, np.where(at_stroke, self.geometry.stroke_mm, self.displacement_mm + v * dt), self.displacement_mm
        )
        self.velocity_mm_s = np.where(live_np, v, self.velocity_mm_s)
        self.done = self.done | (at_stroke & live_np)
        group_np = groups.numpy()
        return BatchStep(
            time_s=self.time_s.copy(),
            force_n=force.numpy()[0],
            displacement_mm=self.displacement_mm.copy(),
            sigma_mpa=group_np.max(axis=0),
            group_stress_mpa=group_np,
            done=self.done.copy(),
            out_of_distribution=self._bounds.outside(features),
        )


def surrogate_process(geometry: Geometry, model: str | None = None) -> SurrogateProcess:
    """The ``surrogate`` backend of ``forgerl.registry``: the shipped model of the geometry (``model`` None or
    ``"shipped"``) or the one at ``model`` (a model file or a ``train-surrogate`` run folder)."""
    from forgerl.surrogate.artifact import resolve

    return SurrogateProcess(resolve(model, geometry.name), geometry)
