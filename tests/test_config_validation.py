"""Every configuration value is checked at start, with a message that names it; on the command
line each such error is one line on stderr and a non-zero exit.

Where the check lives: GatewayConfig (rate, algorithms, timeouts, retries), SensorSnapshot
(per-frame timeouts), Gateway (the vehicle's pressure limit against the DBC), PlausibilityLimits,
ControllerVehicleParams (vehicle file), the CLI (durations), the signal map (its own tests,
tests/test_signal_map.py::test_map_validation_errors: unknown message or signal, units, signs).
"""
from __future__ import annotations

import itertools
import math
import re
import subprocess
import sys
from importlib import resources

import can
import pytest

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams, VehicleFileError
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.cli import main as cli
from rcp_gateway.wire.codec import Codec

VEHICLE_TEXT = (resources.files("sim_plant.vehicles") / "suv_thesis.toml").read_text()
_channels = itertools.count()


def _gateway(config=None, vehicle=None):
    bus = can.Bus(interface="virtual", channel=f"cfg-{next(_channels)}")
    try:
        return Gateway(bus, Codec(), config or GatewayConfig(), SimulatedClock(1e-3), vehicle=vehicle)
    finally:
        bus.shutdown()


# -- GatewayConfig ------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [49.9, 1000.1, 0.0, -200.0, math.nan, math.inf])
def test_rate_outside_50_to_1000_hz(rate):
    with pytest.raises(ValueError, match="outside 50-1000 Hz"):
        GatewayConfig(rate_hz=rate)


@pytest.mark.parametrize("rate", [50.0, 200.0, 1000.0])
def test_rate_limits_themselves_are_allowed(rate):
    assert GatewayConfig(rate_hz=rate).period == pytest.approx(1.0 / rate)


@pytest.mark.parametrize("kw, fragment", [
    ({"algorithm": "pid"}, "unknown algorithm 'pid'"),
    ({"shadows": ("yaw-rat",)}, "unknown algorithm 'yaw-rat'"),
    ({"algorithm": "yaw-rate", "shadows": ("yaw-rate",)}, "shadow algorithm must differ from the active one"),
    ({"shadows": ("lateral-force", "lateral-force")}, "from each other"),
    ({"timeout_factor": 0.0}, "timeout_factor 0.0 outside 1-100"),
    ({"timeout_factor": -4.0}, "timeout_factor -4.0 outside"),
    ({"timeout_factor": 0.5}, "timeout_factor 0.5 outside"),
    ({"timeout_factor": math.nan}, "timeout_factor nan outside"),
    ({"send_retries": -1}, "send_retries -1 outside 0-10"),
    ({"plausibility": {"yaw_accel": 1.0}}, "plausibility must be PlausibilityLimits"),
])
def test_gateway_config_errors_name_the_value(kw, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        GatewayConfig(**kw)


@pytest.mark.parametrize("timeout", [0.0, -0.05, math.nan, math.inf, "0.1"])
def test_frame_timeouts_must_be_positive_seconds(timeout):
    with pytest.raises(ValueError, match=r"frame_timeouts\['WHL_SPD'\] must be a positive number of seconds"):
        _gateway(GatewayConfig(frame_timeouts={"WHL_SPD": timeout}))


def test_frame_timeouts_only_for_expected_input_frames():
    with pytest.raises(ValueError, match="not expected on this bus"):
        _gateway(GatewayConfig(expected_frames=("SAS_Steering",), frame_timeouts={"WHL_SPD": 0.1}))
    with pytest.raises(ValueError, match="not input frames of the DBC"):
        _gateway(GatewayConfig(expected_frames=("ESC_TgPrs",)))


# -- the pressure limit against the DBC ---------------------------------------------------------
def _vehicle(max_pressure_bar):
    text = re.sub(r"(?m)^(\[esc\][^\[]*?)^max_pressure_bar = [0-9.]+", rf"\g<1>max_pressure_bar = {max_pressure_bar}",
                  VEHICLE_TEXT, flags=re.S)
    assert f"max_pressure_bar = {max_pressure_bar}" in text
    return text


def test_pressure_limit_above_the_0x3a0_range_is_refused(tmp_path):
    """0x3A0 carries 12 bit x 0.1 bar = 409.5 bar: a higher limit could not be sent as commanded."""
    (tmp_path / "v.toml").write_text(_vehicle(409.6))
    v = ControllerVehicleParams.from_toml(tmp_path / "v.toml")
    with pytest.raises(ValueError, match=r"\[esc\] max_pressure_bar = 409.6 bar is above the ESC_TgPrs range of 409.5 bar"):
        _gateway(vehicle=v)
    (tmp_path / "ok.toml").write_text(_vehicle(409.5))
    assert _gateway(vehicle=ControllerVehicleParams.from_toml(tmp_path / "ok.toml")).max_pressure_bar == 409.5


# -- the vehicle file (controller side) ---------------------------------------------------------
@pytest.mark.parametrize("old, new, fragment", [
    ("cg_to_front_axle = 1.1990", "cg_to_front_axle = 3.0", "cg_to_front_axle must lie inside the wheelbase"),
    ("ratio = 16.47", "ratio = 0.0", "[steering] ratio = 0.0 must be > 0"),
    ("rolling_radius = 0.35", "rolling_radius = -0.35", "[wheel] rolling_radius = -0.35 must be > 0"),
    ("torque_per_bar_rear = 12.0", "torque_per_bar_rear = \"12\"", "[brakes] torque_per_bar_rear = '12' is not a finite number"),
    ("torque_per_bar_front = 30.0", "torque_per_bar_front = nan", "[brakes] torque_per_bar_front = nan is not a finite number"),
    ("yaw_inertia = 4013.9", "yaw_inertia = inf", "[body] yaw_inertia = inf is not a finite number"),
    ("track_rear = 1.620", "track_rear = true", "[body] track_rear = True is not a finite number"),
    ("cornering_stiffness_rear = 127200.0", "cornering_stiffnes_rear = 127200.0", "missing key(s) the controller needs: [esc] cornering_stiffness_rear"),
    ("[esc]", "[esc\n", "not valid TOML"),
])
def test_vehicle_file_errors_name_the_key(tmp_path, old, new, fragment):
    assert old in VEHICLE_TEXT
    path = tmp_path / "v.toml"
    path.write_text(VEHICLE_TEXT.replace(old, new, 1))
    with pytest.raises(VehicleFileError) as err:
        ControllerVehicleParams.from_toml(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


# -- on the command line: one line, non-zero --------------------------------------------------------
def _one_line_error(argv, capsys) -> str:
    try:
        rc = cli.main(argv)
    except SystemExit as exit_:     # argparse's own errors
        rc = exit_.code
    err = capsys.readouterr().err.strip()
    assert rc not in (0, None), (argv, err)
    assert "\n" not in err and "Traceback" not in err and err, err
    return err


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--rate-hz", "20"], "gateway rate 20.0 Hz outside 50-1000 Hz"),
    (["simulate", "--algorithm", "pid"], "unknown algorithm 'pid'"),
    (["simulate", "--algorithm", "yaw-rate", "--shadow", "yaw-rate"], "shadow algorithm must differ"),
    (["run", "--channel", "x", "--interface", "virtual", "--rate-hz", "1001"], "outside 50-1000 Hz"),
    (["run", "--channel", "x", "--interface", "virtual", "--shadow", "lateral-force", "--shadow", "lateral-force"],
     "from each other"),
    (["run", "--channel", "x", "--interface", "virtual", "--duration", "0"], "--duration must be > 0 s"),
    (["run", "--channel", "x", "--interface", "virtual", "--status-every", "-1"], "--status-every must be >= 0 s"),
    (["run", "--channel", "x", "--interface", "virtual", "--time-scale", "0.5"], "time_scale must be >= 1"),
    (["run", "--channel", "x", "--interface", "virtual", "--algorithm", "lateral"], "unknown algorithm 'lateral'"),
    (["compare", "x.log", "--algorithms", "yaw-rate,pid"], "pid"),
    (["compare", "{log}", "--rate-hz", "10"], "outside 50-1000 Hz"),
    (["simulate", "--bogus-option"], "unrecognized arguments: --bogus-option"),
])
def test_cli_config_errors_are_one_line(argv, fragment, capsys, tmp_path):
    log = tmp_path / "one.log"      # a readable log, so the rate is what is wrong
    log.write_text("(0.000000) vcan0 0C0#0000000000000000\n")
    assert fragment in _one_line_error([a.replace("{log}", str(log)) for a in argv], capsys)


def test_cli_vehicle_file_errors_are_one_line(tmp_path, capsys):
    high = tmp_path / "high.toml"
    high.write_text(_vehicle(500.0))
    for argv in (["run", "--channel", "x", "--interface", "virtual", "--duration", "0.05", "--vehicle-file", str(high)],
                 ["simulate", "--vehicle", str(high)]):
        assert "above the ESC_TgPrs range of 409.5 bar" in _one_line_error(argv, capsys)
    broken = tmp_path / "broken.toml"
    broken.write_text(VEHICLE_TEXT.replace("ratio = 16.47", "ratio = -16.47"))
    err = _one_line_error(["run", "--channel", "x", "--interface", "virtual", "--duration", "0.05",
                           "--vehicle-file", str(broken)], capsys)
    assert "[steering] ratio = -16.47 must be > 0" in err


def test_the_installed_command_prints_one_line_and_exits_2():
    out = subprocess.run([sys.executable, "-m", "rcp_gateway.cli.main", "run", "--channel", "x",
                          "--interface", "virtual", "--algorithm", "bogus"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
