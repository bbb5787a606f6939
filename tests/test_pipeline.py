"""run-all's orchestration: the stages it plans, skipping what is done, resuming what was stopped, refusing a
folder of another run. The stages themselves are the subcommands tested elsewhere; here they are replaced by a
recorder so that the logic is checked in milliseconds."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from forgerl import cli
from forgerl.errors import InputError
from forgerl.pipeline import PRESETS, RECORD, Stage, plan, run_all
from tests.cli import assert_usage_error, run_in_process


class Recorder:
    """Stands in for ``run_subcommand``: records each call, writes into the stage's folder, can fail once."""

    def __init__(self, fail_on: str | None = None) -> None:
        self.calls: list[list[str]] = []
        self.fail_on = fail_on

    def __call__(self, argv):
        self.calls.append(list(argv))
        out = argv[argv.index("--out") + 1]
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "partial").write_text("x")
        if argv[0] == self.fail_on:
            raise KeyboardInterrupt
        return {"steps": 10, "paragraph": "p", "rollouts_done": 3}


def test_plan_chains_every_stage_on_the_previous_ones_output():
    stages = plan("cylinder", PRESETS["quick"], 7)
    assert [s.name for s in stages] == ["dataset", "surrogate", "policy", "validate-test", "validate-random",
                                        "validate-range", "report"]
    argv = {s.name: s.argv for s in stages}
    assert argv["surrogate"][argv["surrogate"].index("--data") + 1] == "{out}/dataset"
    assert argv["policy"][argv["policy"].index("--surrogate") + 1] == "{out}/surrogate"
    assert argv["report"][argv["report"].index("--agent") + 1] == "{out}/policy"
    assert argv["report"][argv["report"].index("--model") + 1] == "{out}/surrogate"
    for stage in stages:  # one seed end to end, one mesh for every FE stage
        assert stage.argv[stage.argv.index("--seed") + 1] == "7"
        if stage.name not in ("surrogate", "policy"):
            assert stage.argv[stage.argv.index("--mesh") + 1] == "10x16"
    # Every stage parses as the subcommand it names (a preset typo would fail here, not after an hour).
    parser = cli.build_parser(cli._commands())
    for stage in stages:
        parser.parse_args(stage.resolved("somewhere"))
    assert "--set" not in argv["policy"]  # the cylinder trains on the algorithm's preset alone


def test_the_bone_policy_stage_trains_with_the_shipped_agents_settings():
    from forgerl.process import BONE
    from forgerl.rl.agent_file import load_agent
    from forgerl.rl.presets import AgentPreset, preset_from_flags

    policy = next(s for s in plan("bone", PRESETS["quick"], 7) if s.name == "policy").argv
    sets = [policy[i + 1] for i, a in enumerate(policy) if a == "--set"]
    preset = preset_from_flags(policy[policy.index("--algo") + 1], "--smooth" in policy, sets)
    assert preset.n_envs == 128 and preset.teacher_transitions > 0 and preset.pretrain_steps > 0
    _, record = load_agent(None, BONE)
    # A field added after the agent was saved held its default then.
    recorded = {**AgentPreset().to_json(), **record["preset"]}
    assert json.loads(json.dumps(preset.to_json())) == json.loads(json.dumps(recorded))


def test_the_summarys_commands_read_back_in_a_shell_as_the_stages_arguments(tmp_path, monkeypatch):
    """A stage may pass a JSON dict (``--set 'extra={"ent_coef": ...}'``): pasted unquoted into a shell, its
    quotes would be stripped and ``--set`` would fail to read it."""
    monkeypatch.setattr(cli, "run_subcommand", Recorder())
    summary = run_all("bone", "quick", tmp_path / "run", 0, quiet=True)
    stages = plan("bone", PRESETS["quick"], 0)
    assert [shlex.split(c) for c in summary["commands"]] == [["forgerl", *s.argv] for s in stages]
    quoted = Stage("policy", ("train-policy", "--set", 'extra={"ent_coef":"auto","target_entropy":-3}'), "policy")
    assert shlex.split(quoted.command) == ["forgerl", *quoted.argv]  # the case that needs the quoting


def test_the_bone_surrogate_stage_counts_the_force_as_the_shipped_bone_surrogate_does():
    from forgerl.cli import _commands, build_parser
    from forgerl.surrogate.artifact import resolve

    argv = next(s for s in plan("bone", PRESETS["quick"], 7) if s.name == "surrogate").resolved("somewhere")
    shipped = resolve("shipped", "bone").meta["settings"]
    assert build_parser(_commands()).parse_args(argv).force_floor == shipped["force_floor"] < 1.0


@pytest.mark.parametrize("geometry", ["cylinder", "bone"])
def test_the_paper_preset_has_the_budgets_of_the_shipped_surrogate_and_agent(geometry):
    """``run-all --preset paper`` retrains what is shipped: the dataset's rollouts and mesh, the surrogate's
    iterations and the agent's algorithm and transition budget are the ones the shipped files record."""
    from forgerl.fe.hex_mesh import DEFAULT_BONE_3D_MESH
    from forgerl.process import geometry_by_name
    from forgerl.rl.agent_file import load_agent
    from forgerl.surrogate.artifact import resolve

    argv = {s.name: s.argv for s in plan(geometry, PRESETS["paper"], 0)}
    meta = resolve("shipped", geometry).meta
    dataset = meta["dataset"]["config"]
    assert int(argv["dataset"][argv["dataset"].index("--episodes") + 1]) == dataset["episodes"]
    assert "--mesh" not in argv["dataset"]  # the default mesh, which the shipped dataset used
    assert dataset.get("mesh") is None and dataset.get("backend_kwargs", {}).get("mesh") in (None, DEFAULT_BONE_3D_MESH)
    assert int(argv["surrogate"][argv["surrogate"].index("--iterations") + 1]) == meta["settings"]["iterations"]
    agent, record = load_agent(None, geometry_by_name(geometry))  # SB3 keeps the budget given to learn()
    assert int(argv["policy"][argv["policy"].index("--steps") + 1]) == agent._total_timesteps
    assert argv["policy"][argv["policy"].index("--algo") + 1] == record["algo"]


def test_rerun_skips_done_stages_and_restarts_the_stopped_one(tmp_path, monkeypatch):
    out = tmp_path / "run"
    stopped = Recorder(fail_on="train-policy")
    monkeypatch.setattr(cli, "run_subcommand", stopped)
    with pytest.raises(KeyboardInterrupt):
        run_all("cylinder", "quick", out, 0, quiet=True)
    assert [c[0] for c in stopped.calls] == ["generate-dataset", "train-surrogate", "train-policy"]
    assert set(json.loads((out / RECORD).read_text())["stages"]) == {"dataset", "surrogate"}
    (out / "policy" / "agent_last.zip").write_text("half-written")

    again = Recorder()
    monkeypatch.setattr(cli, "run_subcommand", again)
    summary = run_all("cylinder", "quick", out, 0, quiet=True)
    assert [c[0] for c in again.calls] == ["train-policy", "validate-policy", "validate-policy",
                                           "validate-policy", "report"]
    assert not (out / "policy" / "agent_last.zip").exists()  # the stopped run's files were removed first
    assert summary["stages"]["dataset"]["skipped"] and not summary["stages"]["report"]["skipped"]
    assert all("--json" in c for c in again.calls)

    nothing = Recorder()
    monkeypatch.setattr(cli, "run_subcommand", nothing)
    run_all("cylinder", "quick", out, 0, quiet=False)
    assert nothing.calls == []


def test_a_folder_of_another_run_is_refused_before_any_work(tmp_path, monkeypatch):
    out = tmp_path / "run"
    monkeypatch.setattr(cli, "run_subcommand", Recorder())
    run_all("cylinder", "quick", out, 0, quiet=True)
    late = Recorder()
    monkeypatch.setattr(cli, "run_subcommand", late)
    with pytest.raises(InputError, match="dataset stage had other settings"):
        run_all("cylinder", "quick", out, 1, quiet=True)
    assert late.calls == []
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="holds no run-all run"):
        run_all("cylinder", "quick", tmp_path / "other", 0, quiet=True)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_a_failed_stage_stops_the_run_with_its_reason(tmp_path, monkeypatch):
    def failing(argv):
        return {"status": "failed", "reason": "FE solve failed"} if argv[0] == "train-surrogate" else {}

    monkeypatch.setattr(cli, "run_subcommand", failing)
    summary = run_all("cylinder", "quick", tmp_path / "run", 0, quiet=True)
    assert (summary["status"], summary["failed_stage"], summary["reason"]) == ("failed", "surrogate", "FE solve failed")
    assert set(json.loads((tmp_path / "run" / RECORD).read_text())["stages"]) == {"dataset"}


@pytest.mark.parametrize(("arguments", "fragment"), [
    (("--preset", "fast"), "--preset 'fast' is not allowed"),
    (("--preset", "quick", "--geometry", "cube"), "--geometry 'cube' is not allowed"),
])
def test_bad_run_all_input_is_one_line(tmp_path, arguments, fragment):
    assert_usage_error(run_in_process("run-all", *arguments, "--out", str(tmp_path / "run"), "--json"), fragment)
    assert not (tmp_path / "run").exists()
