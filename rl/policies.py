"""The paper's critic (SPEC §6) as an SB3 ``ContinuousCritic``, and the TD3/SAC policies that use it.

SB3's default critic concatenates observation and action and feeds one MLP. The paper's critic keeps two
input paths, observation 3 → 50 → 50 and action 1 → 50, adds them, and runs the sum through a common path
50 → 50 → 1 (ReLU throughout; the action path is linear up to the join, as in MATLAB's
``additionLayer`` examples, and the ReLU follows the sum). Only the Q-networks differ, so the critic is a
subclass that swaps them, and the policies override ``make_critic`` alone (the SB3 way, not a fork).
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

OBSERVATION_PATH = (50, 50)
"""Widths of the critic's observation path (the last one is the join width)."""

COMMON_PATH = (50,)
"""Hidden widths of the common path after the join (then a linear unit gives Q)."""


class AddJoinQ(nn.Module):
    """Q(s, a) with separate observation and action paths joined by addition.

    :param observation_dim: size of the (extracted) observation.
    :param action_dim: size of the action.
    :param observation_path: hidden widths of the observation path; the last is the join width.
    :param common_path: hidden widths after the join.
    :param activation_fn: activation of every hidden layer.
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        observation_path: tuple[int, ...] = OBSERVATION_PATH,
        common_path: tuple[int, ...] = COMMON_PATH,
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = observation_dim
        for k, size in enumerate(observation_path):
            layers.append(nn.Linear(width, size))
            # No activation on the last layer before the join: the sum is activated once, after adding.
            if k < len(observation_path) - 1:
                layers.append(activation_fn())
            width = size
        self.observation_path = nn.Sequential(*layers)
        self.action_path = nn.Linear(action_dim, width)
        common: list[nn.Module] = [activation_fn()]
        for size in common_path:
            common += [nn.Linear(width, size), activation_fn()]
            width = size
        common.append(nn.Linear(width, 1))
        self.common_path = nn.Sequential(*common)

    def forward(self, observation: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.common_path(self.observation_path(observation) + self.action_path(action))


class AddJoinCritic(ContinuousCritic):
    """``ContinuousCritic`` whose Q-networks are ``AddJoinQ`` (module docstring); ``net_arch`` is ignored in
    favour of ``observation_path``/``common_path``.

    :param observation_path: hidden widths of the observation path.
    :param common_path: hidden widths after the join.
    The other parameters are ``ContinuousCritic``'s.
    """

    def __init__(
        self,
        *args: Any,
        observation_path: tuple[int, ...] = OBSERVATION_PATH,
        common_path: tuple[int, ...] = COMMON_PATH,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        features_dim = int(kwargs["features_dim"])  # the policies always pass the critic's arguments by name
        activation_fn = kwargs.get("activation_fn", nn.ReLU)
        action_dim = int(self.action_space.shape[0])
        self.q_networks = []
        for idx in range(self.n_critics):
            q_net = AddJoinQ(features_dim, action_dim, tuple(observation_path), tuple(common_path), activation_fn)
            # Same attribute names as the parent's, so the concatenating nets it built are replaced, not kept.
            self.add_module(f"qf{idx}", q_net)
            self.q_networks.append(q_net)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(q_net(features, actions) for q_net in self.q_networks)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.q_networks[0](features, actions)


class _AddJoinCriticMixin:
    """Swaps the policy's critic for ``AddJoinCritic``; shared by the TD3/DDPG and the SAC policy.

    :param critic_observation_path: hidden widths of the critic's observation path.
    :param critic_common_path: hidden widths of its common path.
    """

    critic_kwargs: dict[str, Any]
    device: th.device

    def __init__(
        self,
        *args: Any,
        critic_observation_path: tuple[int, ...] = OBSERVATION_PATH,
        critic_common_path: tuple[int, ...] = COMMON_PATH,
        **kwargs: Any,
    ) -> None:
        # Set before the parent's __init__, which builds the critic through make_critic.
        self.critic_observation_path = tuple(critic_observation_path)
        self.critic_common_path = tuple(critic_common_path)
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)  # type: ignore[attr-defined]
        paths = {"observation_path": self.critic_observation_path, "common_path": self.critic_common_path}
        return AddJoinCritic(**critic_kwargs, **paths).to(self.device)


class AddJoinTD3Policy(_AddJoinCriticMixin, TD3Policy):
    """TD3/DDPG policy with the add-join critic (``_AddJoinCriticMixin``'s parameters, then ``TD3Policy``'s;
    ``net_arch={"pi": [50, 50, 50], "qf": []}`` for the paper's actor)."""


class AddJoinSACPolicy(_AddJoinCriticMixin, SACPolicy):
    """SAC policy with the add-join critic (``_AddJoinCriticMixin``'s parameters, then ``SACPolicy``'s)."""


class EnsembleActor(nn.Module):
    """Actors of one architecture whose actions are averaged: an ensemble of trained agents as one actor, for
    acting only (``forgerl.rl.ensemble``; training it is not defined).

    :param members: the actors (SB3 ``Actor`` modules of the same class and sizes).
    """

    def __init__(self, members: list[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, *args: Any, **kwargs: Any) -> th.Tensor:
        return th.stack([member(*args, **kwargs) for member in self.members]).mean(dim=0)

    def set_training_mode(self, mode: bool) -> None:
        self.train(mode)


class _EnsembleActorMixin:
    """Builds the policy's actor (and TD3's target actor) as an ``EnsembleActor`` of ``ensemble_size`` copies of
    the parent's actor; the critic is the parent's (one member's, kept so that the zip loads as the algorithm).

    :param ensemble_size: number of member actors.
    """

    def __init__(self, *args: Any, ensemble_size: int = 2, **kwargs: Any) -> None:
        self.ensemble_size = int(ensemble_size)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> EnsembleActor:
        make = super().make_actor  # type: ignore[misc]
        return EnsembleActor([make(features_extractor) for _ in range(self.ensemble_size)])


class EnsembleTD3Policy(_EnsembleActorMixin, AddJoinTD3Policy):
    """``AddJoinTD3Policy`` whose actor averages DDPG/TD3 members (``_EnsembleActorMixin``)."""


class EnsembleSACPolicy(_EnsembleActorMixin, AddJoinSACPolicy):
    """``AddJoinSACPolicy`` whose actor averages SAC members' actions (deterministic: each member's squashed
    mean; ``_EnsembleActorMixin``)."""
