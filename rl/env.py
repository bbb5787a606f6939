"""Gymnasium environment over any Process (FE, homogeneous stand-in, surrogate)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from forgerl.episode import draw_surface, transition
from forgerl.errors import InputError
from forgerl.process import Geometry, Measurement, Process, geometry_by_name, scaled_observation
from forgerl.registry import make_process


class CompressionEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    ## Description

    Hot compression of TNM-B1 at 1150 °C between flat dies (Stendal et al., SPEC §5). Each step is one
    1 s control interval of the press: the agent changes the die velocity, the Process (the implicit FE,
    the analytic homogeneous stand-in or a learned surrogate) deforms the workpiece for one interval, and
    the reward scores the measured element stress against the goal of 61 MPa. Every episode runs on a
    fresh synthetic flow-stress surface drawn from the episode seed.

    ## Action Space

    `Box(-1, 1, (1,), float32)`: the die-velocity change Δv as a fraction of the geometry's press limit,
    ±3e-3 mm/s (cylinder) or ±5e-3 mm/s (bone); it is added to the current die velocity.

    ## Observation Space

    `Box(-1, 10, (3,), float32)`: (F, v, d) scaled to ≈ 0 … 1 by `forgerl.process.scaled_observation`:
    die force over `force_scale_n` (5 kN cylinder, 4 MN bone), die velocity over `velocity_scale_mm_s`
    (0.05 / 0.25 mm/s), die displacement over the stroke. The bounds are a generous envelope (a velocity
    one press limit below 0 ends the episode; the stroke caps d at 1), not a normalisation. The element
    stress is not observed (no press measures it); it is in `info`.

    ## Rewards

    Paper Eq. 20 (`forgerl.process.reward`) on Δσ = σ − 61 MPa: +3 for |Δσ| ≤ 2, +1 for 2 < |Δσ| ≤ 5,
    0 for Δσ < −5, −30 for Δσ > 5; −1000 when the die velocity turns negative. A failed Process
    (`forgerl.process.ProcessFailure`, e.g. an FE solve) gives `forgerl.episode.FAILURE_REWARD` (−1000).

    ## Starting State

    d = 0, no load, v = 0.0052 mm/s (cylinder) or 0.0286 mm/s (bone), i.e. 0.0013 1/s. The surface's
    seed is drawn from the env's `np_random`, so `reset(seed=s)` reproduces the episode;
    `options={"global_scale": λ}` fixes λ_global (0.785 … 1.445; otherwise uniform in 0.95 … 1.28).

    ## Episode End

    Terminated when the die reaches the stroke (2.2027 mm cylinder, 17.5067 mm bone, per die), when the
    die velocity turns negative, or when the FE solve fails (`info["fe_failed"] = True`, the solver's
    message in `info["fe_error"]`). Truncated by the registered step limit (2000 / 4000 steps, ≈ 3× the
    constant-rate time).

    ## Arguments

    `gymnasium.make("forgerl/CylinderCompression-v0", backend="fe", backend_kwargs={"mesh": "10x16"})` (or
    `forgerl/BoneCompression-v0`) after `import forgerl.rl`, which registers both ids;
    `gymnasium.make("forgerl.rl:forgerl/...")` imports it on the way:

    - `backend`: a name of `forgerl.registry.BACKENDS`: `"fe"` (default, the implicit FE) or `"homogeneous"`
      (the analytic stand-in), or any backend registered later (a surrogate).
    - `backend_kwargs`: the backend factory's keyword arguments, e.g. the FE's `mesh` (`"NRxNZ"`, default
      the geometry's: 20x32 cylinder, 24x4x4 3D bone) and `friction`, the homogeneous `stress_factor`.
    - `process`: any object implementing the Process seam; overrides `backend` (tests).

    `info` of every reset and step: `sigma_mpa` (element stress), `time_s`, `force_n`,
    `die_velocity_mm_s`, `displacement_mm`, `global_scale`, `surface_seed`, `fe_failed`, and the
    process's own extras under `process`.

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        geometry: str | Geometry,
        backend: str = "fe",
        backend_kwargs: Mapping[str, Any] | None = None,
        process: Process | None = None,
    ) -> None:
        self.geometry = geometry_by_name(geometry) if isinstance(geometry, str) else geometry
        self.process = process if process is not None else make_process(self.geometry, backend, backend_kwargs)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 10.0, shape=(3,), dtype=np.float32)
        self._measurement: Measurement | None = None
        self._surface_info: dict[str, Any] = {}

    def _observe(self, m: Measurement) -> tuple[np.ndarray, dict[str, Any]]:
        obs = np.asarray(scaled_observation(m, self.geometry), dtype=np.float32)
        info = {
            "sigma_mpa": m.element_stress_mpa,
            "time_s": m.time_s,
            "force_n": m.force_n,
            "die_velocity_mm_s": m.die_velocity_mm_s,
            "displacement_mm": m.displacement_mm,
            "fe_failed": False,
            "process": dict(m.info),
            **self._surface_info,
        }
        return obs, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        scale = options.pop("global_scale", None)
        if options:
            raise InputError(f"unknown reset options {sorted(options)}; allowed: global_scale")
        # Drawn even when λ_global is fixed, so one env seed means one roughness whatever the scale.
        surface_seed = int(self.np_random.integers(2**31 - 1))
        surface = draw_surface(self.geometry, surface_seed, scale)
        self._surface_info = {"global_scale": float(surface.global_scale), "surface_seed": surface_seed}
        self._measurement = self.process.reset(surface)
        return self._observe(self._measurement)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        current = self._measurement
        assert current is not None, "reset() first"
        fraction = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        step = transition(self.process, current, fraction * self.geometry.max_velocity_change_mm_s)
        if step.measurement is None:
            # A failed solve leaves the last converged state as the final observation.
            obs, info = self._observe(current)
            info.update(fe_failed=True, fe_error=step.reason)
            return obs, step.reward, True, False, info
        self._measurement = step.measurement
        obs, info = self._observe(step.measurement)
        return obs, step.reward, step.status is not None, False, info
