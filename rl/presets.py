"""One settings preset per algorithm (DDPG, TD3, SAC), every setting documented, and the agent built from it.

The paper's DDPG (SPEC §6, Table 3; MATLAB's Reinforcement Learning Toolbox) mapped onto SB3:

- **Networks**: actor 3 → 50 → 50 → 50 → 1, ReLU, tanh output (SB3's TD3 actor ends in tanh); critic with
  the observation path 3 → 50 → 50 and the action path 1 → 50 added, then 50 → 50 → 1
  (``forgerl.rl.policies.AddJoinCritic``). TD3 and SAC use the same sizes (SAC's actor outputs a mean and a
  log-std head from the same 3 × 50 trunk and squashes with tanh).
- **Replay 1e6, minibatch 256, learning rate 1e-3 (actor and critic), γ 0.99**: SB3's ``buffer_size``,
  ``batch_size``, ``learning_rate``, ``gamma`` directly.
- **Target smoothing factor 1e-3**: SB3's ``tau`` (Polyak: θ' ← τθ + (1 − τ)θ'). The paper also lists a
  "soft update coefficient" 0.003. MATLAB's DDPG has only one such setting (``TargetSmoothFactor``, with
  ``TargetUpdateFrequency`` 1); we read 0.003 as that factor of a different run and keep 1e-3, Table 3's
  value; ``tau`` is a preset field, so ``--tau 0.003`` is one flag away. Neither value decides much here:
  with several gradient steps per interval the target lags by ≈ 1/τ = 1000 gradient steps, a few
  episodes.
- **Ornstein–Uhlenbeck noise, "variance 0.1, decay 1e-6"**: MATLAB's OU model (R2020) is
  x ← x + θ(μ − x)Ts + V·√Ts·N(0, 1) with ``MeanAttractionConstant`` θ = 0.15 by default and ``Variance``
  V multiplied as a standard deviation despite its name; after every step V ← V(1 − ``VarianceDecayRate``).
  SB3's ``OrnsteinUhlenbeckActionNoise`` is x ← x + θ(μ − x)dt + σ√dt·N(0, 1), so the mapping is σ = V,
  θ = 0.15, dt = Ts = 1 s, on the tanh output (the action before the press-limit scale), plus the decay,
  which SB3 lacks (``DecayingOUNoise``). A decay of 1e-6 per step is negligible over our budgets
  (e^−0.1 after 1e5 steps of one env); it is kept for fidelity. (Reading V as a variance, σ = √0.1 ≈ 0.32,
  was measured in SPEC §6: most early episodes then end at v < 0 within a few intervals.)

What the paper's values leave open, and the choices made here (they decide the wall time, SPEC §6):

- **Many envs**: ``n_envs`` = 32 surrogate episodes step in one torch call; an interval of 32 episodes
  costs about what one costs, so experience is cheap and the gradient steps dominate the wall time.
- **Replay ratio**: ``train_freq`` = 1 vector step (32 transitions) and ``gradient_steps`` = 8, i.e. one
  gradient step per 4 transitions: cheap transitions are spent on more data, not on more updates per datum.
- **Noise scale**: σ = 0.1 of the press limit is MATLAB's value read as above; its stationary standard
  deviation σ/√(2θ) ≈ 0.18 of the press limit (±0.55 µm/s per interval on the cylinder) keeps early
  episodes alive long enough to reach the plastic stretch, where the reward is earned.
- **Learning starts**: 1000 transitions of SB3's warm-up, which draws actions uniformly in [−1, 1]: such a
  random walk of ±3 µm/s steps from 5.2 µm/s reverses the die within a few intervals, so the warm-up is
  kept short (it still shows the critic the −1000 of a reversing die) and the noisy actor explores the
  rest, starting near Δv = 0, i.e. near the constant velocity, whose episodes run through the plastic
  stretch.
- **Which algorithm ships**: on the cylinder's surrogate, without a teacher, the paper's DDPG collapsed to
  reversing the die (every episode −1000) and TD3's noisy training average never passed the criterion (its
  deterministic policy held σ 1–4 MPa above the band); SAC (automatic entropy, no OU noise) passed the
  criterion after ≈ 6 min and kept improving, so the cylinder's agent is SAC. On the bone, with the teacher
  below, SAC and DDPG pass the criterion (TD3 does not within 1.5 M transitions); at 1.5 M SAC held the
  band best on the FE test surfaces, and DDPG, run on to 3 M, held it better than SAC at 3 M (±2 MPa 0.837
  against 0.790, σ never above 66 MPa), at up to 4 % more time, so the bone's agent is DDPG, the paper's
  algorithm (the README's policy section has the table). DDPG stays the default of ``train-policy``
  because it is the paper's algorithm. The shipped bone agent averages the actions of three such DDPG runs
  (``forgerl.rl.ensemble``; ±2 MPa 0.894 on the FE test surfaces against the best single run's 0.837).
- **A teacher's transitions (``teacher_transitions``, ``pretrain_steps``; 0 by default)**: on the bone the
  agent starts at the initial velocity, below the band, where every interval earns 0, and SAC alone
  climbed out of it slowly (best 50-episode average 538 after 2.35 M transitions, 44 min). Seeding the
  buffer with 200 k transitions of a noisy privileged PID on the surrogate and 10 k gradient steps on them
  before the first interaction (``forgerl.rl.demonstrations``) passed the bone's criterion of 800 within
  ≈ 10 min (SAC and DDPG alike). The agent still observes (F, v, d) only; the teacher reads σ during
  training, as the reward does. The shipped bone agent's members are 3 M-transition DDPG runs with it (the
  ``paper`` pipeline preset trains one with that budget).
- **Choosing the agent (``selection_every``, ``selection_surfaces``; off by default)**: the training
  average judges the noisy policy on its own surfaces, and a DDPG run's deterministic policy swings from
  one evaluation to the next (on the bone, held-out mean reward 1252 → 1027 → 413 within 250 k
  transitions); on seed 4 the best-average agent ran σ over the band on every surface (FE ±2 MPa 0.392)
  while the same run's best held-out checkpoint held 0.846. So the bone's runs score the deterministic
  policy every 50 k transitions on 128 held-out surrogate surfaces and keep the best
  (``forgerl.rl.selection``).
- **Learning-rate decay (``learning_rate_final``; None by default, Table 3's constant rate)**: a linear decay
  to 1e-4 over 3 M transitions was tried on the bone against those swings: seed 3 ended about where the
  constant rate did (best held-out score 1305 against 1315), seed 4 collapsed to a slow policy (1103
  against 1310); it is not used.
- **SAC's entropy target (``extra={"ent_coef": "auto", "target_entropy": -3}``)**: on the bone, with SB3's
  default target (−1, the action's dimension; a policy spread of ≈ 9 % of the press limit per interval) the
  SAC agent held σ 2–4 MPa under the band, the margin against the −30 above it that a policy this noisy
  needs during training; at −3 (≈ 1 %) it held more of the band on the same surrogate, teacher and seed 3,
  at −5 less than at −3. On seed 4 the order of −1 and −3 is reversed, so it is a setting to try, not a
  measured rule.
- **Reward scale**: the agent learns from 0.01 × the paper's reward (logs and the criterion use the
  paper's): critic targets of order ±10 instead of ±1000 are reached within a few hundred Adam steps from
  the default initialisation; a positive scale leaves the optimal policy unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise, VectorizedActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from forgerl.errors import InputError
from forgerl.registry import parse_arguments

ALGORITHMS = ("ddpg", "td3", "sac")
"""The algorithms ``train-policy --algo`` offers."""

SAVE_CRITERION = {"cylinder": 400.0, "bone": 800.0}
"""The paper's save criterion: the 50-episode average reward an agent must exceed (SPEC §6)."""


@dataclass(frozen=True)
class AgentPreset:
    """Every setting of one training run (module docstring for the reasons)."""

    algo: str = "ddpg"
    """``ddpg``, ``td3`` or ``sac`` (SB3's classes of those names)."""
    n_envs: int = 32
    """Surrogate episodes stepped together (one ``SurrogateVecEnv``)."""
    actor_layers: tuple[int, ...] = (50, 50, 50)
    """Hidden widths of the actor (ReLU; tanh output)."""
    critic_observation_path: tuple[int, ...] = (50, 50)
    """Hidden widths of the critic's observation path (the last is the join width)."""
    critic_common_path: tuple[int, ...] = (50,)
    """Hidden widths of the critic's path after the join, then the linear Q unit."""
    learning_rate: float = 1e-3
    """Adam step size of actor and critic (Table 3)."""
    learning_rate_final: float | None = None
    """Adam step size at the end of the ``--steps`` budget, reached linearly from ``learning_rate`` (None:
    constant, Table 3's)."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity in transitions (Table 3)."""
    batch_size: int = 256
    """Minibatch size (Table 3)."""
    gamma: float = 0.99
    """Discount (Table 3)."""
    tau: float = 1e-3
    """Target smoothing factor (Table 3; module docstring for the 0.003)."""
    noise_sigma: float = 0.1
    """OU σ on the tanh action (MATLAB's "variance" V, module docstring); 0 turns the noise off (SAC explores
    by its entropy term and uses none)."""
    noise_theta: float = 0.15
    """OU mean attraction θ (MATLAB's default)."""
    noise_decay: float = 1e-6
    """Relative decay of σ per env step (MATLAB's ``VarianceDecayRate``)."""
    learning_starts: int = 1000
    """Transitions of uniform random actions before the first gradient step."""
    train_freq: int = 1
    """Vector steps between two training phases."""
    gradient_steps: int = 8
    """Gradient steps per training phase."""
    reward_scale: float = 0.01
    """Factor on the reward the agent learns from (module docstring); logs and the criterion use the paper's."""
    smooth_penalty: float = 0.0
    """Reward penalty per unit |Δv| / press limit (the ``--smooth`` variant; 0: the paper's reward)."""
    teacher_transitions: int = 0
    """Transitions of the privileged-PID teacher put in the replay buffer before training
    (``forgerl.rl.demonstrations``; 0: none, the paper's protocol)."""
    teacher_noise: float = 0.1
    """Standard deviation of the noise on the teacher's action, as a fraction of the press limit."""
    pretrain_steps: int = 0
    """Gradient steps on the teacher's transitions before the first interaction."""
    selection_every: int = 0
    """Transitions between two scores of the deterministic policy on held-out surrogate surfaces, the best kept
    as ``agent_selected.zip`` (``forgerl.rl.selection``; 0: none, the paper's choice by the training average)."""
    selection_surfaces: int = 128
    """Held-out surfaces of that score (one batched env each)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Algorithm-specific SB3 arguments (TD3's target noise, SAC's entropy coefficient)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise InputError(f"unknown algorithm {self.algo!r}; allowed: {', '.join(ALGORITHMS)}")
        for name in ("n_envs", "buffer_size", "batch_size", "train_freq", "gradient_steps"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}={getattr(self, name)} is not allowed; it must be ≥ 1")
        if self.selection_every < 0 or self.selection_surfaces < 1:
            raise InputError(f"selection_every={self.selection_every} must be ≥ 0 and "
                             f"selection_surfaces={self.selection_surfaces} ≥ 1")
        if min(self.teacher_transitions, self.pretrain_steps) < 0 or self.teacher_noise < 0:
            raise InputError("teacher_transitions, teacher_noise and pretrain_steps must be ≥ 0")
        if self.pretrain_steps and not self.teacher_transitions:
            raise InputError(f"pretrain_steps={self.pretrain_steps} needs teacher transitions to train on "
                             "(--set teacher_transitions=N)")
        if self.learning_starts < 0 or self.noise_sigma < 0 or self.smooth_penalty < 0 or self.reward_scale <= 0:
            raise InputError("learning_starts, noise_sigma and smooth_penalty must be ≥ 0, reward_scale > 0")
        if self.learning_rate_final is not None and self.learning_rate_final <= 0.0:
            raise InputError(f"learning_rate_final={self.learning_rate_final} must be > 0 (or None: constant)")
        if not 0.0 < self.tau <= 1.0 or not 0.0 < self.gamma < 1.0 or self.learning_rate <= 0.0:
            raise InputError(f"tau {self.tau} must be in (0, 1], gamma {self.gamma} in (0, 1), learning_rate > 0")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


SMOOTH_PENALTY = 1.0
"""Penalty of the ``--smooth`` variant: a full-limit Δv costs one reward unit, a third of an in-band
interval (+3), so the agent still prefers the band but no longer chatters between ±limit for it."""

PRESETS: dict[str, AgentPreset] = {
    "ddpg": AgentPreset(),
    # TD3's defaults for the extras (target policy noise 0.2 clipped at 0.5, actor every 2nd update).
    "td3": AgentPreset(algo="td3", extra={"policy_delay": 2, "target_policy_noise": 0.2, "target_noise_clip": 0.5}),
    # SAC: entropy-driven exploration (no OU noise), automatic entropy coefficient; SB3's default τ 0.005
    # would be a change of algorithm setting, so Table 3's τ stays.
    "sac": AgentPreset(algo="sac", noise_sigma=0.0, extra={"ent_coef": "auto"}),
}
"""The preset of each algorithm."""


def preset_for(algo: str, smooth: bool = False, **overrides: Any) -> AgentPreset:
    """The preset of ``algo``, with the smooth penalty if asked and any field overridden by name."""
    if algo not in PRESETS:
        raise InputError(f"unknown algorithm {algo!r}; allowed: {', '.join(ALGORITHMS)}")
    unknown = sorted(set(overrides) - set(AgentPreset.__dataclass_fields__))
    if unknown:
        allowed = ", ".join(AgentPreset.__dataclass_fields__)
        raise InputError(f"unknown preset field(s) {', '.join(unknown)}; allowed: {allowed}")
    preset = replace(PRESETS[algo], **overrides)
    return replace(preset, smooth_penalty=SMOOTH_PENALTY) if smooth and preset.smooth_penalty == 0 else preset


def preset_from_flags(algo: str, smooth: bool, assignments: Iterable[str] | None) -> AgentPreset:
    """The preset of ``train-policy``'s ``--algo``, ``--smooth`` and ``--set FIELD=VALUE`` flags (JSON lists
    become the dataclass's tuples)."""
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in parse_arguments(assignments, "--set").items()}
    return preset_for(algo, smooth=smooth, **overrides)


class DecayingOUNoise(OrnsteinUhlenbeckActionNoise):
    """SB3's OU noise with MATLAB's variance decay: σ ← σ(1 − decay) after every sample.

    :param mean: noise mean.
    :param sigma: initial σ.
    :param theta: mean attraction.
    :param dt: sample time (s).
    :param decay: relative decay of σ per sample.
    """

    def __init__(self, mean: np.ndarray, sigma: np.ndarray, theta: float, dt: float, decay: float) -> None:
        super().__init__(mean=mean, sigma=sigma, theta=theta, dt=dt)
        self.decay = decay

    def __call__(self) -> np.ndarray:
        noise = super().__call__()
        self._sigma = self._sigma * (1.0 - self.decay)
        return noise


def build_agent(preset: AgentPreset, env: VecEnv, seed: int, tensorboard_log: str | None = None) -> OffPolicyAlgorithm:
    """The SB3 algorithm of the preset on this vectorised env (CPU; torch threads are the caller's)."""
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.utils import LinearSchedule

    from forgerl.rl.policies import AddJoinSACPolicy, AddJoinTD3Policy

    policy_kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(preset.actor_layers), "qf": list(preset.critic_common_path)},
        "critic_observation_path": preset.critic_observation_path,
        "critic_common_path": preset.critic_common_path,
    }
    noise = None
    if preset.noise_sigma > 0:
        sigma = np.full(1, preset.noise_sigma)
        single = DecayingOUNoise(np.zeros(1), sigma, preset.noise_theta, 1.0, preset.noise_decay)
        noise = VectorizedActionNoise(single, env.num_envs)
    common: dict[str, Any] = {
        "learning_rate": preset.learning_rate if preset.learning_rate_final is None
        else LinearSchedule(preset.learning_rate, preset.learning_rate_final, 1.0),
        "buffer_size": preset.buffer_size,
        "learning_starts": preset.learning_starts,
        "batch_size": preset.batch_size,
        "tau": preset.tau,
        "gamma": preset.gamma,
        "train_freq": (preset.train_freq, "step"),
        "gradient_steps": preset.gradient_steps,
        "action_noise": noise,
        "policy_kwargs": policy_kwargs,
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": tensorboard_log,
        **preset.extra,
    }
    if preset.algo == "sac":
        return SAC(AddJoinSACPolicy, env, **common)
    algorithm = DDPG if preset.algo == "ddpg" else TD3
    return algorithm(AddJoinTD3Policy, env, **common)
