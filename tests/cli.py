"""Run the ``forgerl`` command in a subprocess, as a user would, or in this process where only its exit code and
output matter (a refusal: the subprocess's start-up, ≈ 3 s of imports, is most of such a test's time)."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from typing import Any


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "forgerl.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def run_in_process(*args: str) -> subprocess.CompletedProcess[str]:
    """``forgerl.cli.main`` on these arguments, its output captured; an exception it lets out fails the test."""
    from forgerl.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            code = main(list(args))
        except SystemExit as exit_:  # argparse's refusals
            code = exit_.code if isinstance(exit_.code, int) else 1
    return subprocess.CompletedProcess(list(args), code, stdout.getvalue(), stderr.getvalue())


def run_json(*args: str, timeout: float = 300.0) -> dict[str, Any]:
    """Run with --json; the command must succeed and print exactly one JSON object on stdout."""
    result = run_cli(*args, "--json", timeout=timeout)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def assert_usage_error(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    """Exit 2, one line on stderr naming the bad value, no traceback."""
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
