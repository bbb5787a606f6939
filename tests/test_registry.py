"""The registries of backends and controllers: names and arguments, lazy resolution, the CLI's KEY=VALUE."""

import subprocess
import sys

import pytest

from forgerl.errors import InputError
from forgerl.process import CYLINDER
from forgerl.registry import BACKENDS, Registry, make_process, parse_arguments, register_controller


def test_backend_names_and_arguments():
    assert BACKENDS.names() == ("fe", "homogeneous", "surrogate")
    assert make_process(CYLINDER, "fe", {"mesh": "6x10"}).mesh.n_elements == 60
    assert make_process(CYLINDER, "fe", {"mesh": "6x10", "friction": 0.2}).settings.solver.friction == 0.2
    assert make_process(CYLINDER, "homogeneous", {"stress_factor": 1.2}).stress_factor == 1.2
    with pytest.raises(InputError, match="unknown backend 'abaqus'; allowed: fe, homogeneous, surrogate"):
        make_process(CYLINDER, "abaqus")
    with pytest.raises(InputError, match="unknown argument 'mesh' for backend homogeneous; allowed: stress_factor"):
        make_process(CYLINDER, "homogeneous", {"mesh": "6x10"})
    with pytest.raises(InputError, match="backend fe argument friction='high' is not allowed; it must be float or int"):
        make_process(CYLINDER, "fe", {"friction": "high"})


def test_required_arguments_and_replacing_an_entry():
    registry = Registry("thing", {"pair": lambda left, right=0: (left, right)})
    with pytest.raises(InputError, match="thing pair needs the argument\\(s\\) left; allowed: left, right"):
        registry.build("pair")
    assert registry.build("pair", left=1) == (1, 0)
    with pytest.raises(ValueError, match="already registered"):
        registry.register("pair", lambda: None)
    registry.register("pair", lambda left: left, replace=True)
    assert registry.build("pair", left=3) == 3
    with pytest.raises(ValueError, match="already registered"):
        register_controller("pid", "forgerl.controllers:press_pid")


def test_entries_are_imported_on_first_use_and_the_core_never_imports_the_fe():
    """A later module registers itself by path; nothing outside ``fe/`` imports ``forgerl.fe``."""
    script = """
import sys
import forgerl.cli, forgerl.episode, forgerl.controllers, forgerl.registry, forgerl.rl.env, forgerl.rl.evaluate
import forgerl.dataset.generate, forgerl.material.commands, forgerl.material.homogeneous, forgerl.benchmarks
from forgerl.registry import make_controller, make_process, register_backend
from forgerl.process import BONE

register_backend("stand-in", "forgerl.surrogate_stand_in_for_test:missing")
assert not any(m.startswith("forgerl.fe") for m in sys.modules), sorted(sys.modules)
register_backend("biased", "forgerl.material.homogeneous:HomogeneousProcess")
process = make_process(BONE, "biased", {"stress_factor": 0.9})
make_controller("pid", {"kp": 2.0})
assert process.stress_factor == 0.9
assert not any(m.startswith("forgerl.fe") for m in sys.modules), sorted(sys.modules)
make_process(BONE, "fe", {"mesh": "6x2x2"})
assert "forgerl.fe.process" in sys.modules
print("ok")
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


@pytest.mark.parametrize(
    "texts,expected",
    [
        (["kp=0.5", "ki=2"], {"kp": 0.5, "ki": 2}),
        (["mesh=10x16", "flow_curve=a=b.csv"], {"mesh": "10x16", "flow_curve": "a=b.csv"}),
        (["chosen_element=null", "on=true", 'name="7"'], {"chosen_element": None, "on": True, "name": "7"}),
        (None, {}),
    ],
)
def test_key_value_arguments_are_read_as_json_where_they_parse(texts, expected):
    assert parse_arguments(texts, "--backend-arg") == expected


@pytest.mark.parametrize(
    "texts,fragment",
    [(["kp"], "--controller-arg 'kp' is not KEY=VALUE"), (["=1"], "'=1' is not KEY=VALUE"),
     (["kp=1", "kp=2"], "gives 'kp' twice")],
)
def test_malformed_key_value_arguments_are_named(texts, fragment):
    with pytest.raises(InputError, match=fragment):
        parse_arguments(texts, "--controller-arg")
