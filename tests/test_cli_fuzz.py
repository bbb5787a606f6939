"""Random argument strings at every subcommand (issue 8): whatever a user types, ``forgerl`` exits with 0, 1
or 2, never prints a traceback, and writes nothing but the outputs it was named.

The arguments mix each subcommand's own options, values that hit its edges (negative, huge, NaN, badly
formed meshes, folders and files where the other is expected, symlinks) and random text. A few options are
appended last (argparse keeps the last value) so that an argument list that happens to be valid runs a
small job: two surfaces, a 2x3 FE mesh, the homogeneous back-end, one worker.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from forgerl import cli

CHEAP = {
    "surface": [],
    "surface-stats": ["--n", "2"],
    "profile": [],
    "simulate": ["--mesh", "2x3"],
    "generate-dataset": ["--backend", "homogeneous", "--workers", "1", "--engine", "local", "--episodes", "2"],
    "dataset-info": [],
    "evaluate": ["--backend", "homogeneous", "--workers", "1"],
    "bench": ["--repeats", "1", "--episodes", "2", "--mesh", "2x3"],
}

EDGE_VALUES = [
    "0", "1", "2", "-1", "1.115", "0.95,1.28", "1e9", "-1e9", "nan", "inf", "-inf", "", " ", "x", "2x3", "1x1",
    "-3x5", "100000x100000", "cylinder", "bone", "sphere", "fixed", "constant-rate", "constant-velocity", "pid",
    "privileged-pid", "homogeneous", "fe", "local", "dask", "dataset", "out", "out/sub", "file.txt",
    "file.txt/sub", "folder", "link", "curve.csv", "4294967296", "9" * 30, "--json", "--help",
]
"""Values at the edges; ``file.txt``, ``folder``, ``link`` and ``curve.csv`` exist in the sandbox."""

OUTPUT_OPTIONS = ("--plot", "--csv", "--out")

VALID = {
    "surface": ["--scale", "1.0"],
    "surface-stats": [],
    "profile": ["--geometry", "bone"],
    "simulate": ["--geometry", "cylinder", "--controller", "fixed", "--csv", "out.csv"],
    "generate-dataset": ["--geometry", "cylinder", "--out", "out"],
    "dataset-info": ["folder"],
    "evaluate": ["--geometry", "cylinder", "--controller", "pid", "--scales", "1.0"],
    "bench": ["fe"],
}
"""A valid start per subcommand: half the examples add random tokens to it, so that one odd value among
valid ones gets through to the checks after parsing and to the writes."""


def _options(name: str) -> list[str]:
    parser = cli.build_parser(cli._commands())
    subparsers = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted({o for a in subparsers.choices[name]._actions for o in a.option_strings if o.startswith("--")})


def _arguments(name: str) -> st.SearchStrategy[list[str]]:
    # No NUL: a command line cannot hold one (C strings).
    text = st.text(alphabet=st.characters(blacklist_characters="\x00"), max_size=6)
    token = st.one_of(st.sampled_from(_options(name)), st.sampled_from(EDGE_VALUES), text)
    start = st.sampled_from([[], VALID[name]])
    return st.tuples(start, st.lists(token, max_size=4)).map(
        lambda drawn: [name, *drawn[0], *drawn[1], *CHEAP[name]]
    )


@contextlib.contextmanager
def _sandbox(root: Path) -> Iterator[Path]:
    """A fresh working folder with a file, a folder, a symlink and a flow curve, as the current directory."""
    folder = root / f"run{len(list(root.iterdir()))}"
    folder.mkdir()
    (folder / "file.txt").write_text("keep")
    (folder / "folder").mkdir()
    (folder / "link").symlink_to("file.txt")
    (folder / "curve.csv").write_text("plastic strain,stress\n0,60\n0.5,70\n2.0,75\n")
    former = Path.cwd()
    os.chdir(folder)
    try:
        yield folder
    finally:
        os.chdir(former)


def _state(folder: Path) -> dict[Path, tuple[int, int]]:
    return {p: (p.lstat().st_mtime_ns, p.lstat().st_size) for p in folder.rglob("*")}


def _named_outputs(argv: list[str], folder: Path) -> list[Path]:
    named = [argv[i + 1] for i, token in enumerate(argv[:-1]) if token in OUTPUT_OPTIONS]
    return [Path(os.path.realpath(folder / value)) for value in named if value.strip()]


def _inside(path: Path, outputs: list[Path]) -> bool:
    """An output, inside one, or a folder made on the way to one."""
    resolved = Path(os.path.realpath(path))
    return any(resolved == out or out in resolved.parents or (resolved in out.parents and resolved.is_dir())
               for out in outputs)


@pytest.fixture(scope="module")
def sandboxes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.mark.parametrize("name", sorted(CHEAP))
@settings(max_examples=30, deadline=timedelta(seconds=60), database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_arguments_exit_0_1_or_2_without_traceback_or_stray_files(
    sandboxes: Path, name: str, data: st.DataObject
) -> None:
    argv = data.draw(_arguments(name))
    out, err = io.StringIO(), io.StringIO()
    with _sandbox(sandboxes) as folder:
        before = _state(folder)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main(argv)
            except SystemExit as exit_:  # argparse: usage errors and --help
                code = exit_.code if isinstance(exit_.code, int) else 0
        after = _state(folder)
    event(f"exit {code}")  # --hypothesis-show-statistics: how many examples got past the checks
    assert code in (0, 1, 2), (argv, err.getvalue())
    assert "Traceback" not in err.getvalue(), argv
    changed = [p for p, stamp in after.items() if before.get(p) != stamp]
    outputs = _named_outputs(argv, folder)
    assert all(_inside(p, outputs) for p in changed), (argv, changed)
    if code == 0 and "--json" in argv and not any(t.startswith(("-h", "--h")) for t in argv):
        json.loads(out.getvalue())
