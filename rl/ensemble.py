"""Several trained agents as one: their actions averaged, saved as one SB3 zip (beyond the paper).

Agents of one recipe trained from different seeds, or chosen at different points of one run, err in
different places: on the bone one holds the base's band a little high, another hands over to the shaft a
little late. The mean of their deterministic actions (the tanh outputs, before the press-limit scale) errs
less than any of them where their errors differ. The ensemble is an ordinary agent zip of the members'
algorithm whose policy's actor is an ``EnsembleActor`` of the members' actors
(``forgerl.rl.policies.EnsembleTD3Policy`` / ``EnsembleSACPolicy``), so every command that loads an agent
(``validate-policy``, ``evaluate --controller ddpg``, ``report``) loads it unchanged; its critic is the first
member's (no command uses it for acting). Members must share the geometry, the algorithm, the network sizes
and the surrogate they were trained on; the record lists each member's file hash and preset.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from forgerl.errors import InputError
from forgerl.process import Geometry
from forgerl.rl.agent_file import agent_hash, agent_path, algorithm_class, load_agent

NETWORK_FIELDS = ("actor_layers", "critic_observation_path", "critic_common_path")
"""Preset fields the members must agree on (the actors are averaged layer for layer)."""


def _check_members(records: Sequence[dict[str, Any]], agents: Sequence[str | Path]) -> None:
    first = records[0]
    for agent, record in zip(agents[1:], records[1:], strict=True):
        if record["algo"] != first["algo"]:
            raise InputError(f"{agent} is a {record['algo']} agent, {agents[0]} a {first['algo']} one; "
                             "an ensemble's members share one algorithm")
        for name in NETWORK_FIELDS:
            if list(record["preset"][name]) != list(first["preset"][name]):
                raise InputError(f"{agent} has {name}={record['preset'][name]}, {agents[0]} "
                                 f"{first['preset'][name]}; an ensemble's members share the network sizes")
        if record.get("surrogate_sha256") != first.get("surrogate_sha256") or record.get(
                "surrogate_dataset_hash", record.get("surrogate_hash")) != first.get(
                "surrogate_dataset_hash", first.get("surrogate_hash")):
            raise InputError(f"{agent} and {agents[0]} were trained on different surrogates; an ensemble's members "
                             f"share the surrogate its validation compares with")
    if first.get("members"):
        raise InputError(f"{agents[0]} is an ensemble already; list its members instead")


def ensemble_agent(agents: Sequence[str | Path], geometry: Geometry) -> tuple[BaseAlgorithm, dict[str, Any]]:
    """The ensemble of ``agents`` (zips or run folders, at least two) and its record (module docstring)."""
    from forgerl.rl.policies import EnsembleSACPolicy, EnsembleTD3Policy

    if len(agents) < 2:
        raise InputError(f"an ensemble needs at least two agents, got {len(agents)}")
    if "shipped" in map(str, agents):
        raise InputError("'shipped' cannot be a member: list the members' zips or train-policy run folders")
    loaded = [load_agent(agent, geometry) for agent in agents]
    records = [record for _, record in loaded]
    _check_members(records, agents)
    # A fresh copy of the first member carries the algorithm's settings; only its policy is replaced.
    model = algorithm_class(records[0]["algo"]).load(agent_path(agents[0]), device="cpu")
    policy_class = EnsembleSACPolicy if records[0]["algo"] == "sac" else EnsembleTD3Policy
    kwargs = {**model.policy_kwargs, "ensemble_size": len(agents)}
    policy = policy_class(model.observation_space, model.action_space, model.lr_schedule, **kwargs)
    for k, (member, _) in enumerate(loaded):
        policy.actor.members[k].load_state_dict(member.policy.actor.state_dict())
        if hasattr(policy, "actor_target"):
            policy.actor_target.members[k].load_state_dict(member.policy.actor_target.state_dict())
    policy.critic.load_state_dict(model.policy.critic.state_dict())
    policy.critic_target.load_state_dict(model.policy.critic_target.state_dict())
    model.policy, model.policy_class, model.policy_kwargs = policy, policy_class, kwargs
    model._create_aliases()
    record = {**records[0], "members": [_member(a, r, geometry) for a, r in zip(agents, records, strict=True)]}
    return model, record


def _member(agent: str | Path, record: dict[str, Any], geometry: Geometry) -> dict[str, Any]:
    """A member in the ensemble's record: its file hash, preset, and the command and seed of its run (from the
    run folder's ``settings.json`` when it is one or the zip lies in one)."""
    path = agent_path(agent)
    settings = path.parent / "settings.json"
    run = json.loads(settings.read_text()) if settings.is_file() else {}
    return {"file": path.name, "sha256": agent_hash(agent, geometry.name), "preset": record["preset"],
            "seed": run.get("seed"), "command": run.get("command")}


def score_agents(models: dict[str, Any], surrogate: Any, seed: int, surfaces: int) -> dict[str, dict[str, float]]:
    """Each model's deterministic policy on the held-out surfaces of ``seed`` (``forgerl.rl.selection``), by name.

    :param models: SB3 agents by name.
    :param surrogate: the loaded surrogate they act on.
    :param seed: seed of the held-out set (a run scores on its own seed's set; choose another to compare runs).
    :param surfaces: surfaces in the set.
    """
    from dataclasses import asdict

    import torch

    from forgerl.rl.selection import held_out_score, held_out_set

    torch.set_num_threads(1)
    env, seeds, scales = held_out_set(surrogate, seed, surfaces)
    return {name: asdict(held_out_score(model, env, seeds, scales)) for name, model in models.items()}
