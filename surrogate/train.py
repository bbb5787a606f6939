"""Fitting a surrogate to FE rollouts: full-batch Adam on the training split, float64, seeded.

Grey-box: the model's heads depend only on (d, v, dt), not on its state, so a whole open-loop episode is one
batched evaluation — the state at each interval's start is the exclusive cumulative sum of the strain
increments — and the loss is the *open-loop* error over whole episodes, the figure that matters, not a
one-step proxy. The loss sums the squared group-stress error (MPa²), the force error in percent of the
larger of the FE's force and ``force_floor`` × the episode's peak force (%²) and the governing group's
plastic-strain error (in 0.01, weighted 0.3) where the FE stored it.

Black-box: one-step fit (teacher forcing on the FE's previous σ and F, perturbed by noise of 0.5 MPa and 0.5 %
of the force scale so that the autoregressive rollout recovers from its own errors), Gaussian negative
log-likelihood per member with a bounded log-variance; members differ by initialisation and by a bootstrap
resample of the training intervals.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from forgerl.errors import InputError
from forgerl.process import Geometry
from forgerl.surrogate import model as M
from forgerl.surrogate.data import Intervals
from forgerl.surrogate.ops import TorchOps
from forgerl.surrogate.tables import torch_lookup

TRAIN_THREADS = 1
"""Torch threads for training. The model's operations are small (tens of thousands of elements), so OpenMP's
barriers cost more than a second core gains; with the other core busy (a dataset run, the tests), two
threads measured 10× slower per iteration than one."""


@dataclass(frozen=True)
class TrainSettings:
    """Settings of one fit (saved with the model).

    :param family: ``grey`` or ``black`` (``forgerl.surrogate.model``).
    :param iterations: full-batch Adam steps.
    :param learning_rate: Adam's initial learning rate, decayed by a cosine to 1 % of it.
    :param hidden: width of the hidden layers.
    :param force_points: K, the grey-box's force points.
    :param ensemble: M, the black-box's members.
    :param seed: seed of the initial weights, the bootstrap and the split.
    :param force_floor: the grey-box's force error is counted in % of max(|F|, force_floor × the episode's peak
        force), 0 < force_floor ≤ 1. At 1 it is % of the peak; smaller counts the small forces relative to
        themselves — the bone's force before the shaft contact is ≈ 1/15 of its peak, and a policy reads it.
    :param contact_events: give the model a sharp die-position step at each contact event of the FE mesh that
        ``contact_events`` finds in the training rollouts (``forgerl.surrogate.model``).
    """

    family: str = "grey"
    iterations: int = 1500
    learning_rate: float = 3e-3
    hidden: int = 48
    force_points: int = 4
    ensemble: int = 5
    seed: int = 0
    force_floor: float = 1.0
    contact_events: bool = False

    def __post_init__(self) -> None:
        if self.family not in M.FAMILIES:
            raise InputError(f"unknown surrogate family {self.family!r}; allowed: {', '.join(M.FAMILIES)}")
        for name in ("iterations", "hidden", "force_points", "ensemble"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 1 <= value <= 100_000:
                raise InputError(f"{name} = {value!r} is not allowed; it must be an integer in 1 … 100000")
        if not 0.0 < self.learning_rate <= 1.0:
            raise InputError(f"learning rate {self.learning_rate!r} is not allowed; it must be in (0, 1]")
        if not 0.0 < self.force_floor <= 1.0:
            raise InputError(
                f"force floor {self.force_floor!r} is not allowed; it must be in (0, 1] (the fraction of the "
                "episode's peak force below which the force error stops being relative to the force)"
            )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


EVENT_JUMP = 0.04
"""Rise of F/σ within one interval (relative) that counts as a contact event's jump."""
EVENT_SHARE = 0.5
"""Share of the rollouts that must jump at a position for it to be an event of the mesh, not of a profile."""
EVENT_GAP = 0.01
"""Gap (fraction of the stroke) between two jump positions that separates two events."""
EVENT_SPAN = 0.025
"""Widest spread (fraction of the stroke) of one event's jumps over the rollouts; wider clusters (the stretch
after the bone's shaft contact, where the force rises in many small jumps) are not one event."""


def contact_events(train: Intervals, stroke_mm: float) -> tuple[float, ...]:
    """Die positions (fractions of the stroke, at the interval's end) where the force per unit stress jumps by
    more than ``EVENT_JUMP`` within one interval in at least ``EVENT_SHARE`` of the rollouts, within
    ``EVENT_SPAN``: the median position of each such cluster of jumps. The first 2 % of the stroke (the
    elastic loading, where F/σ is not settled) is left out."""
    sigma, end = train.sigma(), train.end_displacement() / stroke_mm
    positions, rollouts = [], []
    pieces = train.episode_slices()
    for i, piece in enumerate(pieces):
        ratio = train.force[piece] / np.maximum(sigma[piece], 1.0)
        jumps = (ratio[1:] > (1.0 + EVENT_JUMP) * ratio[:-1]) & (end[piece][1:] > 0.02)
        positions.extend(end[piece][1:][jumps])
        rollouts.extend([i] * int(jumps.sum()))
    order = np.argsort(positions)
    positions, rollouts = np.asarray(positions)[order], np.asarray(rollouts, dtype=int)[order]
    clusters = np.split(np.arange(positions.size), np.where(np.diff(positions) > EVENT_GAP)[0] + 1)
    return tuple(
        round(float(np.median(positions[c])), 5) for c in clusters
        if c.size and len(set(rollouts[c])) >= EVENT_SHARE * len(pieces) and np.ptp(positions[c]) <= EVENT_SPAN
    )


def structure_for(geometry: Geometry, settings: TrainSettings, events: tuple[float, ...] = ()) -> M.Structure:
    """The model structure of a geometry: its dimensions, measured groups and the nominal area at d = 0, with
    contact-event steps at ``events`` (fractions of the stroke) if the settings ask for them."""
    return M.Structure(
        family=settings.family,
        half_height_mm=geometry.half_height_mm,
        stroke_mm=geometry.stroke_mm,
        initial_velocity_mm_s=geometry.initial_velocity_mm_s,
        reference_area_mm2=geometry.nominal_area_mm2(0.0),
        force_scale_n=geometry.force_scale_n,
        groups=geometry.stress_groups,
        force_points=settings.force_points,
        hidden=settings.hidden,
        ensemble=settings.ensemble,
        event_positions=events if settings.contact_events else (),
    )


@dataclass
class TorchIntervals:
    """``Intervals`` as float64 tensors, rows (1, N), plus what the losses need."""

    d0: torch.Tensor
    v: torch.Tensor
    v_prev: torch.Tensor
    dt: torch.Tensor
    groups: torch.Tensor
    force: torch.Tensor
    peak_force: torch.Tensor
    strain: torch.Tensor
    strain_known: torch.Tensor
    governing: torch.Tensor
    segment_start: torch.Tensor
    previous_sigma: torch.Tensor
    previous_force: torch.Tensor
    lookup: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def to_torch(iv: Intervals) -> TorchIntervals:
    """Tensors of a set of intervals, with each interval's episode start and the episode's peak force."""
    starts = np.flatnonzero(iv.first)
    segment_start = starts[np.searchsorted(starts, np.arange(iv.size), side="right") - 1]
    peak = np.zeros(iv.size)
    sigma = iv.sigma()
    previous_sigma, previous_force = np.roll(sigma, 1), np.roll(iv.force, 1)
    previous_sigma[iv.first], previous_force[iv.first] = 0.0, 0.0
    for piece in iv.episode_slices():
        peak[piece] = max(float(np.abs(iv.force[piece]).max()), 1e-9)

    def row(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))[None]

    return TorchIntervals(
        d0=row(iv.d0),
        v=row(iv.v),
        v_prev=row(iv.v_prev),
        dt=row(iv.dt),
        groups=torch.as_tensor(iv.groups),
        force=row(iv.force),
        peak_force=row(peak),
        strain=row(np.nan_to_num(iv.plastic_strain)),
        strain_known=row(np.isfinite(iv.plastic_strain)),
        governing=torch.as_tensor(iv.groups.argmax(axis=0)),
        segment_start=torch.as_tensor(segment_start),
        previous_sigma=row(previous_sigma),
        previous_force=row(previous_force),
        lookup=torch_lookup(torch.as_tensor(iv.tables), torch.as_tensor(iv.row)),
    )


def grey_open_loop(s: M.Structure, w: dict[str, torch.Tensor], t: TorchIntervals) -> tuple[torch.Tensor, ...]:
    """Open-loop (end strains (S, N), group stresses (G, N), force (1, N)) of whole episodes at once."""
    kin = M.interval_kinematics(s, TorchOps, t.d0, t.v, t.dt, t.v_prev)
    heads = M.grey_heads(s, TorchOps, w, kin)
    increment = heads["ratios"] * kin["strain_increment"]
    before = torch.cumsum(increment, dim=1) - increment
    start = before - before[:, t.segment_start]
    return M.grey_outputs(s, TorchOps, start, heads, kin, t.dt, t.lookup)


def force_error_pct(force: torch.Tensor, t: TorchIntervals, force_floor: float) -> torch.Tensor:
    """Force error (%) of each interval against max(|F_FE|, force_floor × the episode's peak force)."""
    return 100.0 * (force - t.force) / torch.maximum(t.force.abs(), force_floor * t.peak_force)


def grey_loss(s: M.Structure, w: dict[str, torch.Tensor], t: TorchIntervals, force_floor: float) -> torch.Tensor:
    """The grey-box loss of the module docstring."""
    end, groups, force = grey_open_loop(s, w, t)
    stress = ((groups - t.groups) ** 2).sum(dim=0).mean()
    force_term = (force_error_pct(force, t, force_floor) ** 2).mean()
    governing_end = end.gather(0, t.governing[None])
    strain = ((100.0 * (governing_end - t.strain)) ** 2 * t.strain_known).mean()
    return stress + force_term + 0.3 * strain


LOG_VARIANCE_LIMITS = (-10.0, 2.0)
"""Soft bounds of the black-box's predicted log-variance (normalised units)."""


def _bounded_log_variance(raw: torch.Tensor) -> torch.Tensor:
    lo, hi = LOG_VARIANCE_LIMITS
    return lo + (hi - lo) * torch.sigmoid(raw)


def black_state(t: TorchIntervals, noise: torch.Generator | None, s: M.Structure) -> torch.Tensor:
    """The teacher-forced state (previous σ, F), perturbed when a generator is given."""
    sigma, force = t.previous_sigma, t.previous_force
    if noise is not None:
        sigma = sigma + 0.5 * torch.randn(sigma.shape, generator=noise, dtype=sigma.dtype)
        force = force + 0.005 * s.force_scale_n * torch.randn(force.shape, generator=noise, dtype=force.dtype)
    return torch.cat([sigma, force], dim=0)


def black_loss(
    s: M.Structure, w: dict[str, torch.Tensor], t: TorchIntervals, noise: torch.Generator, weights: torch.Tensor
) -> torch.Tensor:
    """Mean Gaussian NLL over members of the normalised one-step deltas; ``weights`` (M, N) bootstrap counts."""
    state = black_state(t, noise, s)
    kin = M.interval_kinematics(s, TorchOps, t.d0, t.v, t.dt, t.v_prev)
    members = M.black_members(s, TorchOps, w, state, kin, t.lookup)
    target = torch.cat(
        [
            (t.groups.max(dim=0, keepdim=True).values - state[0:1]) / M.BLACK_STRESS_STEP_MPA,
            (t.force - state[1:2]) / (M.BLACK_FORCE_STEP * s.force_scale_n),
        ]
    )
    total = torch.zeros((), dtype=torch.float64)
    for i, out in enumerate(members):
        log_variance = _bounded_log_variance(out[2:4])
        nll = 0.5 * (torch.exp(-log_variance) * (out[0:2] - target) ** 2 + log_variance)
        total = total + (nll.sum(dim=0) * weights[i]).sum() / weights[i].sum()
    return total / len(members)


def fit(
    structure: M.Structure,
    train: Intervals,
    settings: TrainSettings,
    progress: bool = True,
    on_epoch: Callable[[int, float], None] | None = None,
) -> tuple[M.Weights, list[float], float]:
    """Fit the weights; returns (weights, loss per iteration, wall time in s).

    :param structure: the model structure (``structure_for``).
    :param train: the training intervals.
    :param settings: the fit's settings.
    :param progress: show a progress bar on stderr.
    :param on_epoch: called with (iteration, loss) after every iteration (the run folder's CSV).
    """
    torch.set_num_threads(TRAIN_THREADS)
    rng = np.random.default_rng(settings.seed)
    weights = {k: torch.tensor(v, requires_grad=True) for k, v in M.initial_weights(structure, rng).items()}
    data = to_torch(train)
    optimiser = torch.optim.Adam(list(weights.values()), lr=settings.learning_rate)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, settings.iterations, settings.learning_rate / 100)
    noise = torch.Generator().manual_seed(settings.seed)
    bootstrap = torch.as_tensor(rng.poisson(1.0, (structure.ensemble, train.size)).astype(np.float64))
    losses: list[float] = []
    start = time.perf_counter()
    bar = tqdm(range(settings.iterations), desc=f"train {structure.family}-box", disable=not progress, leave=False)
    for iteration in bar:
        optimiser.zero_grad()
        if structure.family == "grey":
            loss = grey_loss(structure, weights, data, settings.force_floor)
        else:
            loss = black_loss(structure, weights, data, noise, bootstrap)
        loss.backward()
        optimiser.step()
        schedule.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise InputError(f"training diverged at iteration {iteration} (loss {value}); lower --learning-rate")
        losses.append(value)
        if on_epoch is not None:
            on_epoch(iteration, value)
        if iteration % 20 == 0:
            bar.set_postfix(loss=f"{value:.4g}")
    return {k: v.detach().numpy().copy() for k, v in weights.items()}, losses, time.perf_counter() - start


def start_states(s: M.Structure, w: dict[str, torch.Tensor], t: TorchIntervals) -> tuple[dict[str, Any], Any]:
    """(interval kinematics, state at each interval's start): the grey-box's own open-loop strains, the FE's
    previous σ and F for the black-box."""
    kin = M.interval_kinematics(s, TorchOps, t.d0, t.v, t.dt, t.v_prev)
    if s.family == "grey":
        end, _, _ = grey_open_loop(s, w, t)
        return kin, end - M.grey_heads(s, TorchOps, w, kin)["ratios"] * kin["strain_increment"]
    return kin, black_state(t, None, s)


def monitored_range(structure: M.Structure, weights: M.Weights, train: Intervals) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the monitored features over the training intervals (``start_states``)."""
    t = to_torch(train)
    w = {k: torch.as_tensor(v) for k, v in weights.items()}
    with torch.inference_mode():
        kin, state = start_states(structure, w, t)
        features = M.monitored_features(structure, TorchOps, state, kin).numpy()
    return features.min(axis=1), features.max(axis=1)
