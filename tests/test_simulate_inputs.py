"""A simulate JSON records what the run used (vehicle, gateway rate, faults, ...), and the report's
re-run of that JSON uses it; a JSON written before (no such keys) is re-run with the defaults
and says so ("assumed: not in the JSON")."""
from __future__ import annotations

import json

import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.lockstep.run_plots import run_title
from rcp_gateway.lockstep.simulate import rerun, rerun_assumed, run_inputs, simulate
from rcp_gateway.studies import plots, report_html
from sim_plant.params import load_vehicle

MANEUVER = "step-steer"           # 4 s: short
VEHICLE = "suv-thesis-rigid"      # not the default, brakes only (nothing to compile)
NEW_KEYS = ("vehicle", "rate_hz", "faults", "sensor_faults")


@pytest.fixture(scope="module")
def non_default(tmp_path_factory):
    """`rcp-gateway simulate --json` of a run on another vehicle, gateway rate and with a fault."""
    path = tmp_path_factory.mktemp("inputs") / "run.json"
    assert cli.main(["simulate", "--maneuver", MANEUVER, "--vehicle", VEHICLE, "--rate-hz", "100",
                     "--fault", "drop:0x0D0@1.0-1.2", "--sensor-fault", "offset:yaw_rate:2deg/s@2.5",
                     "--json", str(path)]) == 0
    return json.loads(path.read_text())


def _same_run(a: dict, b: dict) -> bool:
    keep = lambda d: {k: v for k, v in d.items() if k != "timing"}   # noqa: E731 - wall clock only
    return json.loads(json.dumps(keep(a))) == json.loads(json.dumps(keep(b)))


def test_the_json_records_what_the_run_used(non_default):
    assert non_default["vehicle"] == VEHICLE and non_default["rate_hz"] == 100.0
    assert non_default["faults"] == ["drop:0x0D0@1.0-1.2"]
    assert non_default["sensor_faults"] == ["offset:yaw_rate:2deg/s@2.5"]
    assert "not_recorded" not in non_default and rerun_assumed(non_default) == []
    assert non_default["counters"]["faults"]["plant"]["faults"][0]["frames"] > 0   # the fault acted


def test_the_report_re_runs_the_recorded_vehicle_rate_and_faults(non_default):
    again = plots.rerun(non_default)                       # what the report plots
    assert _same_run(again.to_dict(), non_default)          # the same closed loop, bit for bit
    default = simulate(MANEUVER, "yaw-rate")
    assert default.to_dict()["evaluation"] != non_default["evaluation"]   # so the test can tell
    assert again.inputs["vehicle"] == VEHICLE


def test_the_report_names_the_recorded_vehicle(non_default, monkeypatch):
    monkeypatch.setattr(report_html, "_png", lambda *a, **k: "")   # (the plot: re-run above)
    page = report_html.render(non_default)
    assert f"vehicle {VEHICLE}" in page and "assumed" not in page


def test_an_old_json_is_re_run_with_the_defaults_and_says_assumed(non_default, monkeypatch):
    old = {k: v for k, v in non_default.items() if k not in NEW_KEYS}
    assert rerun_assumed(old) == list(NEW_KEYS)
    again = rerun(old)
    assert again.inputs["vehicle"] == "suv-thesis" and again.inputs["rate_hz"] == 200.0
    assert again.inputs["faults"] == [] and again.inputs["sensor_faults"] == []
    assert _same_run(again.to_dict(), simulate(MANEUVER, "yaw-rate").to_dict())
    monkeypatch.setattr(report_html, "_png", lambda *a, **k: "")
    page = report_html.render(old)
    assert "vehicle suv-thesis (assumed: not in the JSON)" in page
    assert "(assumed: not in the JSON)" in run_title(old["maneuver"], old.get("maneuver_params"), 0,
                                                     old.get("vehicle"), vehicle_recorded="vehicle" in old)


def test_inputs_a_json_cannot_hold_are_named():
    from rcp_gateway.wire.faults import Fault
    from sim_plant.maneuvers import make_maneuver
    from sim_plant.params import VehicleParams
    car = load_vehicle(VEHICLE)
    assert run_inputs(MANEUVER, car, 200.0)["vehicle"] == car.name     # a file's VehicleParams: its name
    assert "not_recorded" not in run_inputs(MANEUVER, car, 200.0)
    changed = car.replace(tyre={"friction": 0.5})
    assert isinstance(changed, VehicleParams)
    assert run_inputs(MANEUVER, changed, 200.0)["not_recorded"][0].startswith("vehicle")
    exact = Fault("delay", ids=frozenset({0x0D0}), delay=0.0123456789, start=1.0)   # str() keeps every digit
    assert "not_recorded" not in run_inputs(MANEUVER, "suv-thesis", 200.0, faults=(exact,))
    odd = Fault("drop", ids=frozenset({0x0D0}), delay=0.5, start=1.0)   # a field its kind has no spec for
    got = run_inputs(make_maneuver(MANEUVER), "suv-thesis", 200.0, faults=(odd,))
    assert got["faults"] == [str(odd)]
    assert [n.split(" ")[0] for n in got["not_recorded"]] == ["faults[0]", "maneuver"]
    assert run_inputs(MANEUVER, "suv-thesis", 200.0, controller_options={"kp": 1.0},
                      evaluate_as="sine-with-dwell") == {
        "vehicle": "suv-thesis", "rate_hz": 200.0, "faults": [], "sensor_faults": [],
        "controller_options": {"kp": 1.0}, "evaluate_as": "sine-with-dwell"}
