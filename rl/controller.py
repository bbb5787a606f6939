"""A trained agent behind the Controller seam (registered as ``ddpg``; TD3 and SAC zips load the same way).

The agent sees what a press measures and nothing else: it is not privileged, so the episode loop hands it
``PressMeasurement``s, and it scales the last one (F, v, d) exactly as the training env did
(``forgerl.process.scaled_observation``). Its deterministic action in [−1, 1] times the press limit is the
Δv it returns. Loading (at ``reset``, when the geometry is known) checks the agent's geometry and scaling
(``forgerl.rl.agent_file``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from forgerl.process import Geometry, PressMeasurement, scaled_observation


class AgentController:
    """The agent of a zip or run folder as a Controller.

    :param agent: an SB3 zip, a ``train-policy`` run folder, or None / ``"shipped"`` for the agent shipped
        for the episode's geometry.
    """

    privileged = False

    def __init__(self, agent: str | None = None) -> None:
        self.agent = agent
        self.name = "ddpg"
        self._model: Any = None
        self._geometry: Geometry | None = None

    def reset(self, geometry: Geometry) -> None:
        from forgerl.rl.agent_file import load_agent

        if self._model is None or self._geometry != geometry:
            self._model, record = load_agent(self.agent, geometry)
            self.name = str(record["algo"])
            self._geometry = geometry

    def act(self, history: Sequence[PressMeasurement]) -> float:
        assert self._geometry is not None, "reset() first"
        observation = np.asarray(scaled_observation(history[-1], self._geometry), dtype=np.float32)
        action, _ = self._model.predict(observation, deterministic=True)
        return float(np.clip(action.reshape(-1)[0], -1.0, 1.0)) * self._geometry.max_velocity_change_mm_s
