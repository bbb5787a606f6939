"""Gymnasium environment, evaluation of controllers and (later) DDPG training.

Importing the package registers ``forgerl/CylinderCompression-v0`` and ``forgerl/BoneCompression-v0``;
``gymnasium.make`` takes a backend name of ``forgerl.registry.BACKENDS`` (``backend="fe"``, the default, or
``"homogeneous"``) and its keyword arguments (``backend_kwargs={"mesh": "10x16"}``), see
``forgerl.rl.env.CompressionEnv``.
"""

import gymnasium as gym

from forgerl.process import geometry_by_name

for _id, _geometry in (("forgerl/CylinderCompression-v0", "cylinder"), ("forgerl/BoneCompression-v0", "bone")):
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="forgerl.rl.env:CompressionEnv",
            kwargs={"geometry": _geometry},
            max_episode_steps=geometry_by_name(_geometry).max_episode_steps,
        )
