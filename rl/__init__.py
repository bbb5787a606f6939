"""Gymnasium environment, evaluation of controllers and (later) DDPG training.

Importing the package registers ``forgerl/CylinderCompression-v0`` and ``forgerl/BoneCompression-v0``;
``gymnasium.make`` takes ``backend="fe"`` (default) or ``backend="homogeneous"``, and ``mesh="NRxNZ"`` for
the FE (``forgerl.rl.env.CompressionEnv``).
"""

import gymnasium as gym

from forgerl.episode import MAX_EPISODE_STEPS

for _id, _geometry in (("forgerl/CylinderCompression-v0", "cylinder"), ("forgerl/BoneCompression-v0", "bone")):
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="forgerl.rl.env:CompressionEnv",
            kwargs={"geometry": _geometry},
            max_episode_steps=MAX_EPISODE_STEPS[_geometry],
        )
