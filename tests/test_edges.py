"""Safe edges (issue 8): output paths, worker lifetime, interrupts, locks, limits, normalised configs,
order-free evaluation surfaces and the smaller cases. Each test is named after the case it covers."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forgerl import cli, limits
from forgerl.dataset import generate as generation
from forgerl.dataset import storage
from forgerl.errors import InputError
from forgerl.files import write_atomically
from forgerl.locks import folder_lock
from tests.cli import assert_usage_error, run_cli, run_json

FAST_FE = ("--mesh", "4x6")


def _main(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Run ``forgerl`` in-process: exit code, stdout, stderr."""
    try:
        code = cli.main(list(argv))
    except SystemExit as exit_:
        code = int(exit_.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# 1. what a write may replace ------------------------------------------------------------------------------


def test_case1_a_symlink_is_written_through_and_special_files_are_refused(tmp_path: Path) -> None:
    target = tmp_path / "target.csv"
    target.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    write_atomically(link, lambda tmp: tmp.write_text("new"))
    assert link.is_symlink() and target.read_text() == "new"

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="is a FIFO"):
        write_atomically(fifo, lambda tmp: tmp.write_text("x"))
    server = socket.socket(socket.AF_UNIX)
    sock = tmp_path / "sock"
    server.bind(str(sock))
    try:
        with pytest.raises(InputError, match="is a socket"):
            write_atomically(sock, lambda tmp: tmp.write_text("x"))
    finally:
        server.close()
    assert fifo.is_fifo() and sock.is_socket() and sorted(p.name for p in tmp_path.iterdir()) == [
        "fifo", "link.csv", "sock", "target.csv"
    ]


def test_case1_simulate_csv_refuses_a_fifo_and_writes_through_a_symlink(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    base = ("simulate", "--geometry", "cylinder", "--controller", "fixed", *FAST_FE, "--json")
    assert_usage_error(run_cli(*base, "--csv", str(fifo)), "--csv", "is a FIFO")
    assert fifo.is_fifo()
    if os.geteuid() == 0:  # a device node of our own, so a regression replaces nothing of the system's
        device = tmp_path / "null"
        os.mknod(device, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        assert_usage_error(run_cli(*base, "--csv", str(device)), "--csv", "is a character device")
        assert device.is_char_device()

    target = tmp_path / "real.csv"
    target.write_text("stale")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    figures = run_json(*base[:-1], "--csv", str(link))
    assert link.is_symlink() and target.read_text().startswith("t_s,") and figures["csv"] == str(link)


# 2. workers end with their parent ---------------------------------------------------------------------


def _children(pid: int) -> set[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                found.add(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _all_gone(pids: set[int], within_s: float = 5.0) -> bool:
    """Whether every process of ``pids`` ends within a few seconds (the resource tracker needs a moment)."""
    deadline = time.monotonic() + within_s
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not any(_alive(pid) for pid in pids)


def _start_dataset(out: Path, episodes: int, **popen: object) -> subprocess.Popen[str]:
    """A dataset run in the background; its stderr goes to ``<out>.stderr``, not a pipe, so that workers that
    outlive it (the bug) cannot keep the test waiting for the pipe to close."""
    with open(f"{out}.stderr", "w") as stderr:
        return subprocess.Popen(
            [sys.executable, "-m", "forgerl.cli", "generate-dataset", "--geometry", "cylinder", "--episodes",
             str(episodes), "--workers", "2", *FAST_FE, "--out", str(out), "--json"],
            stdout=subprocess.DEVNULL, stderr=stderr, text=True, **popen,
        )


def _stop(run: subprocess.Popen[str]) -> None:
    run.kill()
    run.wait()


def _wait_for(condition, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def _stored_rollouts(out: Path) -> int:
    try:
        manifest = storage.read_manifest(out)
    except InputError:
        return 0
    if manifest is None:
        return 0
    size = manifest["config"]["shard_size"]
    return sum(len(range(int(k) * size, min((int(k) + 1) * size, manifest["config"]["episodes"])))
               for k in manifest["shards"])


@pytest.mark.parametrize("kill", [signal.SIGKILL, signal.SIGTERM])
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_case2_workers_end_when_the_parent_is_killed(tmp_path: Path, kill: signal.Signals) -> None:
    run = _start_dataset(tmp_path / "ds", 40)
    try:
        _wait_for(lambda: len(_children(run.pid)) >= 3)  # two workers and the resource tracker
        _wait_for(lambda: _stored_rollouts(tmp_path / "ds") >= 1)  # the workers are inside rollouts
        workers = _children(run.pid)
        os.kill(run.pid, kill)
        run.wait(timeout=30)
        assert _all_gone(workers)
    finally:
        _stop(run)


# 3. output paths checked before any computation ------------------------------------------------------


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder this process cannot create files in (root ignores permission bits: /proc refuses it too)."""
    if os.geteuid() == 0:
        return Path("/proc")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    return folder


def test_case3_output_paths_are_refused_before_the_computation(tmp_path: Path) -> None:
    existing = tmp_path / "a-file"
    existing.write_text("keep")
    read_only = _read_only_folder(tmp_path)
    # surface-stats --n 100000 takes over an hour: a refusal within the timeout proves it came first.
    cases = [
        (("surface-stats", "--n", str(limits.MAX_SURFACES), "--plot", str(existing)), "--plot", "not a folder"),
        (("simulate", "--geometry", "cylinder", "--controller", "fixed", "--csv", str(tmp_path)), "--csv",
         "is a folder"),
        (("simulate", "--geometry", "cylinder", "--controller", "fixed", "--csv", str(read_only / "x.csv")),
         "--csv", "cannot write into"),
        (("generate-dataset", "--geometry", "bone", "--episodes", str(limits.MAX_EPISODES),
          "--out", str(read_only / "ds")), "--out", "cannot write into"),
        (("evaluate", "--geometry", "bone", "--controller", "fixed", "--plot", str(existing / "sub")), "--plot",
         "is a file, not a folder"),
    ]
    for argv, *fragments in cases:
        start = time.monotonic()
        assert_usage_error(run_cli(*argv, "--json", timeout=60), *fragments)
        assert time.monotonic() - start < 30
    assert existing.read_text() == "keep" and {p.name for p in tmp_path.iterdir()} <= {"a-file", "read-only"}


def test_case3_a_write_that_fails_after_the_computation_still_prints_the_figures(tmp_path: Path) -> None:
    # The folder passes the edge check, but the evaluation's JSON name is taken by a folder.
    (tmp_path / "cylinder_fixed_evaluation.json").mkdir()
    result = run_cli("evaluate", "--geometry", "cylinder", "--controller", "fixed", "--backend", "homogeneous",
                     "--scales", "1.115", "--plot", str(tmp_path), "--json")
    assert result.returncode == 1
    figures = json.loads(result.stdout)
    assert figures["overall"]["completed"] == 1 and "cylinder_fixed_evaluation.json" in figures["write_errors"][0]
    assert "--plot" in _one_line(result.stderr)


# 4. seeds -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", ["-1", str(limits.MAX_SEED + 1), "1.5"])
def test_case4_every_subcommand_refuses_a_bad_seed_before_writing(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seed: str
) -> None:
    out = tmp_path / "ds"
    commands = [
        ("surface",), ("surface-stats", "--n", "2"), ("profile",), ("dataset-info", str(tmp_path)),
        ("simulate", "--geometry", "cylinder", "--controller", "fixed"), ("bench", "fe"),
        ("evaluate", "--geometry", "cylinder", "--controller", "fixed", "--backend", "homogeneous"),
        ("generate-dataset", "--geometry", "cylinder", "--episodes", "2", "--backend", "homogeneous",
         "--out", str(out)),
    ]
    for argv in commands:
        code, out_text, err = _main(capsys, *argv, "--seed", seed)
        assert code == 2 and out_text == "", argv
        assert f"argument --seed: {seed if seed != '1.5' else repr(seed)}" in _one_line(err)
        assert str(limits.MAX_SEED) in err
    assert not out.exists()


# 5. upper bounds ---------------------------------------------------------------------------------------


def test_case5_sizes_no_machine_here_can_run_are_refused_with_the_limit(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    simulate = ("simulate", "--geometry", "cylinder", "--controller")
    cases = [
        ((*simulate, "constant-velocity", "--velocity", "1e9"), "1000000000.0", "0.0005 … 2 mm/s"),
        ((*simulate, "constant-velocity", "--velocity", "1e-9"), "1e-09", "0.0005 … 2 mm/s"),
        ((*simulate, "fixed", "--mesh", "100000x100000"), "100000x100000", f"at most {limits.MAX_MESH_DIVISIONS}"),
        ((*simulate, "fixed", "--mesh", "200x200"), "200x200", f"{limits.MAX_MESH_ELEMENTS} in all"),
        (("generate-dataset", "--geometry", "cylinder", "--episodes", "1000000000000", "--out", str(tmp_path / "d")),
         "1000000000000", f"1 … {limits.MAX_EPISODES}"),
        (("surface-stats", "--n", "100000000"), "100000000", f"1 … {limits.MAX_SURFACES}"),
        (("bench", "fe", "--repeats", "1000"), "1000", f"1 … {limits.MAX_REPEATS}"),
        (("evaluate", "--geometry", "cylinder", "--controller", "fixed", "--scales", ",".join(["1.0"] * 101)),
         "101", f"at most {limits.MAX_SCALES}"),
    ]
    for argv, *fragments in cases:
        code, _, err = _main(capsys, *argv)
        line = _one_line(err)
        assert code == 2 and all(f in line for f in fragments), (argv, line)
    assert not (tmp_path / "d").exists()


# 6. and 7. interrupts, resuming granularity and the dataset lock ---------------------------------------


@pytest.mark.parametrize(("kill", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_case6_an_interrupt_ends_with_one_line_and_the_conventional_code(
    tmp_path: Path, kill: signal.Signals, code: int
) -> None:
    out = tmp_path / "ds"
    # A terminal's Ctrl-C reaches the whole process group; a scheduler's SIGTERM the parent alone.
    run = _start_dataset(out, 40, start_new_session=True)
    try:
        _wait_for(lambda: _stored_rollouts(out) >= 1)
        workers = _children(run.pid)
        start = time.monotonic()
        os.killpg(run.pid, kill) if kill == signal.SIGINT else os.kill(run.pid, kill)
        run.wait(timeout=30)
        assert time.monotonic() - start < 5.0 and run.returncode == code
    finally:
        _stop(run)
    err = Path(f"{out}.stderr").read_text()
    stored = _stored_rollouts(out)
    assert _one_line(err) == (
        f"forgerl generate-dataset: interrupted after {stored} of 40 rollouts; the same command resumes"
    )
    assert _all_gone(workers)
    assert 1 <= stored < 40 and storage.read_manifest(out)["config"]["shard_size"] == 2


def test_case9_a_small_dataset_resumes_rollout_by_rollout(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert [generation.default_shard_size(n) for n in (1, 6, 20, 21, 100, 200, 5000)] == [1, 1, 1, 2, 5, 10, 10]
    args = ("generate-dataset", "--geometry", "cylinder", "--episodes", "6", "--backend", "homogeneous",
            "--out", str(tmp_path), "--json")
    code, out, _ = _main(capsys, *args)
    assert code == 0 and json.loads(out)["shards"] == 6
    # A folder made with another shard size resumes with its own when --shard-size is not given.
    other = tmp_path / "other"
    assert _main(capsys, *args[:-2], str(other), "--shard-size", "3")[0] == 0
    code, out, _ = _main(capsys, *args[:-2], str(other), "--json")
    assert code == 0 and json.loads(out)["shards_resumed"] == 2 and json.loads(out)["rollouts_run"] == 0


def test_case7_a_second_run_into_a_locked_dataset_folder_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    args = ("generate-dataset", "--geometry", "cylinder", "--episodes", "2", "--backend", "homogeneous",
            "--out", str(tmp_path))
    with folder_lock(tmp_path, "--out"):
        code, _, err = _main(capsys, *args)
        assert code == 2 and f"--out {tmp_path} is being written by another run" in _one_line(err)
        assert list(tmp_path.iterdir()) == []
    # A run killed while it holds the lock leaves no stale lock.
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; from forgerl.locks import folder_lock\n"
         "with folder_lock(Path(sys.argv[1]), '--out'):\n    print('held', flush=True); time.sleep(60)",
         str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    assert _main(capsys, *args)[0] == 2
    holder.kill()
    holder.wait()
    assert _main(capsys, *args)[0] == 0


def test_case7_a_concurrent_run_is_refused_while_the_first_runs(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    first = _start_dataset(out, 40)
    try:
        _wait_for(lambda: (out / storage.MANIFEST).exists())
        second = run_cli("generate-dataset", "--geometry", "cylinder", "--episodes", "40", *FAST_FE, "--workers",
                         "2", "--out", str(out), "--json")
        assert_usage_error(second, f"--out {out} is being written by another run")
        assert first.poll() is None
    finally:
        _stop(first)


# 8. configs compared with their defaults filled in ----------------------------------------------------


def test_case8_the_explicit_default_mesh_resumes_a_dataset_made_without_it(tmp_path: Path) -> None:
    made = generation.DatasetConfig(geometry="cylinder", episodes=3, backend="fe", shard_size=1)
    storage.write_manifest(tmp_path, {"schema_version": storage.SCHEMA_VERSION, "config": made.to_json(),
                                      "shards": {}})
    for spelled in ("20x32", " 20X32 "):
        again = generation.DatasetConfig(geometry="cylinder", episodes=3, backend="fe",
                                         backend_kwargs={"mesh": spelled, "friction": 0.1}, shard_size=1)
        assert generation._prepare_folder(tmp_path, again, force=False)["config"] == made.to_json()
    other = generation.DatasetConfig(geometry="cylinder", episodes=3, backend="fe",
                                     backend_kwargs={"mesh": "10x16"}, shard_size=1)
    with pytest.raises(InputError, match="differs in: backend_kwargs"):
        generation._prepare_folder(tmp_path, other, force=False)


# 9. evaluation surfaces keyed by (seed, λ) --------------------------------------------------------------


def test_case9_reordering_scales_leaves_each_surface_figure_unchanged(capsys: pytest.CaptureFixture[str]) -> None:
    def rows(scales: str) -> dict[float, dict]:
        code, out, _ = _main(capsys, "evaluate", "--geometry", "cylinder", "--controller", "pid", "--backend",
                             "homogeneous", "--scales", scales, "--json")
        assert code == 0
        # Compute per control step is the computer's time, not a figure of the surface: it differs run to run.
        return {
            row["global_scale"]: {k: v for k, v in row.items() if not k.startswith("compute_per_step")}
            for row in json.loads(out)["per_surface"]
        }

    for forward, backward in (("0.95,1.28", "1.28,0.95"), ("1.0,1.2,1.4", "1.4,1.0,1.2")):
        assert rows(forward) == rows(backward)
    alone = rows("1.2")[1.2]
    assert rows("1.0,1.2,1.4")[1.2] == alone


# 10. the smaller cases ------------------------------------------------------------------------------------


def test_case10_negative_looking_values_reach_their_own_check(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _main(capsys, "simulate", "--geometry", "cylinder", "--controller", "fixed", "--mesh", "-3x5")
    assert code == 2 and "'-3x5' does not parse" in _one_line(err)
    code, _, err = _main(capsys, "simulate", "--geometry", "cylinder", "--controller", "constant-velocity",
                         "--velocity", "-1e9")
    assert code == 2 and "die velocity -1000000000.0 mm/s of constant-velocity is not allowed" in _one_line(err)


def test_case10_meshes_too_coarse_are_refused_or_warned_in_user_terms(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _main(capsys, "simulate", "--geometry", "bone", "--controller", "fixed", "--mesh", "1x1x1")
    line = _one_line(err)
    assert code == 2 and "mesh 1x1x1" in line and "at least 3x1x1" in line and "elements_along" not in line
    code, _, err = _main(capsys, "simulate", "--geometry", "bone", "--model", "plane-strain", "--controller", "fixed",
                         "--mesh", "1x1")
    assert code == 2 and "at least 3x1" in _one_line(err)
    with pytest.raises(InputError, match="at least 2x2"):
        limits.check_mesh("cylinder", "1x1")
    assert limits.check_mesh("cylinder", " 2X2") == "2x2" and limits.coarse_mesh_warning("20x32") is None
    code, _, err = _main(capsys, "simulate", "--geometry", "cylinder", "--controller", "fixed", "--mesh", "2x2")
    assert code == 0 and err.startswith("warning: mesh 2x2 has fewer than 4 elements")


def test_case10_flow_curve_errors_count_file_lines(tmp_path: Path) -> None:
    from forgerl.material.yield_table import load_flow_curve_csv

    curve = tmp_path / "curve.csv"
    curve.write_text("strain,stress\n\n0.0,60\n0.1,61\n\n0.1,62\n")
    with pytest.raises(InputError, match="line 6 has 0.1 after 0.1"):
        load_flow_curve_csv(curve)
    curve.write_text("strain,stress\n\n0.0,60\n0.1,-5\n")
    with pytest.raises(InputError, match="line 4 has -5.0"):
        load_flow_curve_csv(curve)


def test_case10_help_shows_no_markup(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _main(capsys, "--help")
    assert code == 0 and "``" not in out and "The forgerl command" in out


def _figures_drawn(monkeypatch: pytest.MonkeyPatch) -> list:
    """Collect every matplotlib figure a plot function saves."""
    from matplotlib.figure import Figure

    saved: list = []
    original = Figure.savefig

    def keep(self: Figure, *args: object, **kwargs: object) -> None:
        saved.append(self)
        original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def _integer_ticks(axis) -> bool:
    low, high = axis.get_ylim()
    ticks = [t for t in axis.get_yticks() if low <= t <= high]
    return len(ticks) >= 2 and all(float(t).is_integer() for t in ticks)


def test_case10_count_axes_have_whole_ticks_and_plots_are_paths(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from forgerl.material.plots import plot_peak_histograms

    saved = _figures_drawn(monkeypatch)
    plot_peak_histograms(np.array([[40.0, 50, 60, 70], [41, 52, 63, 74], [43, 51, 62, 77]]),
                         np.array([42.0, 51, 62, 75]), tmp_path / "hist.png")
    data = tmp_path / "ds"
    assert _main(capsys, "generate-dataset", "--geometry", "cylinder", "--episodes", "3", "--backend",
                 "homogeneous", "--out", str(data))[0] == 0
    code, out, _ = _main(capsys, "dataset-info", str(data), "--plot", str(tmp_path / "info"), "--json")
    assert code == 0 and json.loads(out)["plots"] == [str(tmp_path / "info" / "cylinder_dataset_coverage.png")]
    histogram, coverage = saved
    assert _integer_ticks(histogram.axes[0]) and _integer_ticks(coverage.axes[2])


def test_case10_the_goal_band_is_in_the_legends_of_figs_19_and_20(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from forgerl.rl.evaluate import evaluate, plot_evaluation

    saved = _figures_drawn(monkeypatch)
    trajectories = evaluate("cylinder", "fixed", [1.0, 1.2], backend="homogeneous", progress=False)
    paths = plot_evaluation(trajectories, tmp_path)
    assert all(Path(p).parent == tmp_path for p in paths)
    _, actions, stresses = saved
    for axis in (actions.axes[2], stresses.axes[0]):
        assert "61 ± 2 MPa" in [t.get_text() for t in axis.get_legend().get_texts()]
