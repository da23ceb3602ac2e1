"""Your own algorithm as a plugin (docs/own-algorithm.md, algorithms/registry.py).

The template package is built from the doc's own file blocks into a temporary folder,
installed into a fresh venv (`python -m venv --system-site-packages`, `pip install --no-deps
--no-build-isolation`) and run there through `simulate` and `compare`, by its entry point
name and by `module:Class`. Then the registry's one-line errors, in process."""
from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from plugin_template import entry_points, write_template
from rcp_gateway.algorithms import registry
from rcp_gateway.algorithms.registry import AlgorithmError, check_algorithm, make_controller
from rcp_gateway.logs.reader import read_log
from rcp_gateway.wire.codec import COMMAND_FRAME, STATUS_FRAME, Algorithm, Codec, ControlMode

CODEC = Codec()
(EP_NAME, MODULE_CLASS), = entry_points().items()       # outer-front, my_esc:OuterFrontEsc


def _venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory):
    """(python of a venv with the template installed, seconds the venv + install took)."""
    root = tmp_path_factory.mktemp("plugin")
    src = write_template(root / "my-esc")
    venv = root / "venv"
    t0 = time.perf_counter()
    # --without-pip: this Python's pip does the install (ensurepip would add ~5 s)
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
                   check=True, timeout=120)
    py = _venv_python(venv)
    if sys.prefix != sys.base_prefix:
        # This Python is itself a venv: --system-site-packages reaches the base interpreter's
        # packages, not this venv's (rcp-gateway, its dependencies, pip, setuptools). A .pth
        # adds them after the new venv's own (addsitedir also runs their .pth: editable installs).
        purelib = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                                      capture_output=True, text=True, check=True).stdout.strip())
        parent = [p for p in site.getsitepackages() if Path(p).is_dir()] or [sysconfig.get_path("purelib")]
        (purelib / "_rcp_gateway_parent.pth").write_text(
            "import site; " + "; ".join(f"site.addsitedir({p!r})" for p in parent) + "\n", encoding="utf-8")
    proc = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--no-index", str(src)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    took = time.perf_counter() - t0
    print(f"\nplugin venv + install of the template: {took:.1f} s")
    return py, took, root


def _cli(py: Path, *argv, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}   # the installed package only
    return subprocess.run([str(py), "-m", "rcp_gateway.cli.main", *argv], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env=env)


def test_the_template_is_installed_in_the_venv_and_only_there(plugin_venv):
    py, took, root = plugin_venv
    assert took > 0
    proc = _cli(py, "simulate", "--help", cwd=root)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())
    assert f"installed plugins: {EP_NAME} ({MODULE_CLASS})" in text
    if EP_NAME not in registry.installed_plugins():    # (unless you installed the template here)
        with pytest.raises(AlgorithmError, match=f"unknown algorithm '{EP_NAME}'"):
            check_algorithm(EP_NAME)


@pytest.fixture(scope="module")
def simulated(plugin_venv):
    """simulate by entry point (recorded) and by module:Class, in the plugin venv."""
    py, _, root = plugin_venv
    runs = {}
    for name in (EP_NAME, MODULE_CLASS):
        tag = "ep" if name == EP_NAME else "mc"
        argv = ["simulate", "--algorithm", name, "--shadow", "yaw-rate", "--json", f"{tag}.json"]
        if tag == "ep":
            argv += ["--record", "ep.log"]
        proc = _cli(py, *argv, cwd=root)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[name] = json.loads((root / f"{tag}.json").read_text())
    return runs, root / "ep.log", py, root


def test_simulate_runs_the_plugin_by_entry_point_and_by_module_class(simulated):
    runs, _, _, _ = simulated
    ep, mc = runs[EP_NAME], runs[MODULE_CLASS]
    assert ep["algorithm"] == EP_NAME and mc["algorithm"] == MODULE_CLASS
    for r in (ep, mc):
        assert r["interventions"] >= 1, r["intervention_counts"]
        assert r["status"] == "covered", r["coverage"]
        assert r["evaluation"]["brake_input"]["total_bar_s"] > 10.0
    # the same class either way: the same run (lockstep is deterministic)
    assert ep["intervention_episodes"] == mc["intervention_episodes"]
    assert ep["fmvss126"] == mc["fmvss126"]
    assert ep["shadow_interventions"] == mc["shadow_interventions"]


def test_the_plugins_commands_reach_the_plant_and_the_status_frame_says_external(simulated):
    _, log, _, _ = simulated
    command_id, status_id = CODEC.frame_id(COMMAND_FRAME), CODEC.frame_id(STATUS_FRAME)
    hcu_id = CODEC.frame_id("HCU_WheelPressure")
    commanded, measured, algorithms, modes = [], [], set(), set()
    for msg in read_log(log):
        if msg.arbitration_id == command_id:
            v = CODEC.decode_raw(command_id, bytes(msg.data)).values
            commanded.append(max(v[f"target_pressure_{w}_bar"] for w in ("fl", "fr", "rl", "rr")))
            modes.add(int(v["control_mode"]))
        elif msg.arbitration_id == status_id:
            algorithms.add(int(CODEC.decode_raw(status_id, bytes(msg.data)).values["algorithm"]))
        elif msg.arbitration_id == hcu_id:      # the plant's measured wheel pressures
            v = CODEC.decode_raw(hcu_id, bytes(msg.data)).values
            measured.append(max(v[f"wheel_pressure_{w}_bar"] for w in ("fl", "fr", "rl", "rr")))
    assert max(commanded) > 50.0                           # it brakes ...
    assert int(ControlMode.PRESSURE_CONTROL) in modes
    assert max(measured) > 50.0                            # ... and the HCU builds the pressure
    assert algorithms == {int(Algorithm.EXTERNAL)} == {4}  # GW_Algorithm "External", every frame


def test_compare_counts_the_plugins_interventions_by_both_names(simulated):
    runs, log, py, root = simulated
    proc = _cli(py, "compare", str(log), "--algorithms", f"{EP_NAME},{MODULE_CLASS},yaw-rate",
                "--json", "compare.json", cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((root / "compare.json").read_text())
    per = data["logs"][0]["algorithms"]
    live = runs[EP_NAME]
    for name in (EP_NAME, MODULE_CLASS):
        assert per[name]["status"] == "covered"
        assert per[name]["interventions"] == live["interventions"] >= 1
    assert per["yaw-rate"]["interventions"] == live["shadow_interventions"]["yaw-rate"]["count"]
    assert EP_NAME in proc.stdout and MODULE_CLASS in proc.stdout


# -- the registry's one-line errors, in process -----------------------------------------------

class _Ep:
    """Stands for an importlib.metadata.EntryPoint (name, value, dist)."""
    def __init__(self, name, value):
        self.name, self.value, self.dist = name, value, None


@pytest.fixture
def fake_plugins(monkeypatch):
    def install(**eps):
        monkeypatch.setattr(registry, "installed_plugins", lambda: {n: _Ep(n, v) for n, v in eps.items()})
    return install


class NotAController:
    name = "x"


class WrongAlgorithm:
    name, algorithm = "x", Algorithm.YAW_RATE
    required_inputs, optional_inputs = frozenset({"yaw_rate"}), frozenset()

    def __init__(self, vehicle):
        pass

    def step(self, inputs, dt):
        raise AssertionError

    def reset(self):
        pass


class GoodEsc(WrongAlgorithm):
    algorithm = Algorithm.EXTERNAL


class UnknownInput(GoodEsc):
    required_inputs = frozenset({"yaw_rate", "body_slip"})


@pytest.mark.parametrize("name, message", [
    ("nosuchmodule_xyz:Esc", "no module named 'nosuchmodule_xyz' in this Python"),
    ("json:NoSuchEsc", "module json has no class 'NoSuchEsc'"),
    ("math:pi", "math:pi is a float, not an EscController class"),
    ("test_plugins:NotAController", "is not an EscController: no method step, reset"),
    (":Esc", "expected package.module:Class"),
    ("no-such-algorithm", "unknown algorithm 'no-such-algorithm'"),
])
def test_bad_names_give_one_line(name, message):
    with pytest.raises(AlgorithmError, match=message) as err:
        check_algorithm(name)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("cls, message", [
    ("WrongAlgorithm", "reports algorithm = Algorithm.EXTERNAL"),
    ("UnknownInput", "required_inputs names body_slip, not EscInputs fields"),
])
def test_a_controller_that_breaks_the_interface_is_refused(cls, message):
    with pytest.raises(AlgorithmError, match=message):
        make_controller(f"test_plugins:{cls}")


def test_an_entry_point_with_a_builtins_name_is_an_error_not_a_silent_choice(fake_plugins):
    fake_plugins(**{"yaw-rate": "my_esc:OuterFrontEsc", "mine": "test_plugins:GoodEsc"})
    with pytest.raises(AlgorithmError, match="takes the name of a built-in; rename the entry point"):
        check_algorithm("yaw-rate")
    assert "BROKEN (name of a built-in)" in registry.describe_algorithms()
    assert registry.algorithm_names()[-1] == "mine"
    check_algorithm("lateral-force")                  # the other built-ins are untouched


def test_an_entry_point_resolves_to_its_class_and_is_named_by_it(fake_plugins):
    fake_plugins(mine="test_plugins:GoodEsc", alias="test_plugins:WrongAlgorithm")
    ctrl = make_controller("mine")
    assert isinstance(ctrl, GoodEsc) and ctrl.name == "mine"
    assert make_controller("test_plugins:GoodEsc").name == "test_plugins:GoodEsc"
    with pytest.raises(AlgorithmError, match="Algorithm.EXTERNAL"):
        make_controller("alias")


def test_a_sweep_runs_a_plugin_by_module_class(tmp_path, monkeypatch):
    """sweep: a plugin in [sweep] algorithms; the built-ins' gain axes are not passed to it."""
    import tomllib

    from rcp_gateway.studies import sweep
    monkeypatch.syspath_prepend(str(write_template(tmp_path)))
    config = sweep.parse_sweep(tomllib.loads(
        f"[sweep]\nalgorithms = ['{MODULE_CLASS}', 'yaw-rate']\n[vary]\ncontroller.kp = [1.0]\n"), "t.toml")
    rows = {r["algorithm"]: r for r in sweep.run_sweep(config)["rows"]}
    mine = rows[MODULE_CLASS]
    assert mine["error"] is None and mine["interventions"] >= 1 and mine["brake_input_bar_s"] > 10.0
    assert mine["coverage_status"] == "covered"
    with pytest.raises(sweep.SweepConfigError, match="no module named 'nosuch'"):
        sweep.parse_sweep(tomllib.loads("[sweep]\nalgorithms = ['nosuch:Esc']\n[vary]\nmaneuver.mu = [1.0]\n"))
