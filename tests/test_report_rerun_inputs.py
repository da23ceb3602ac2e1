"""`rcp-gateway report`: a demo.json page re-runs each run from its recorded inputs
(lockstep.simulate.rerun: the vehicle, rate and faults it ran with) and its title names the
recorded vehicle ("assumed" only for a demo.json written before simulate recorded it); a
re-run's title names a non-default gateway rate and the faults (run_plots.run_title)."""
from __future__ import annotations

import json

import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.lockstep import simulate as simulate_mod
from rcp_gateway.lockstep.run_plots import run_title
from rcp_gateway.lockstep.simulate import rerun, simulate
from rcp_gateway.studies import plots, report_html

VEHICLE = "suv-thesis-rigid"      # not the default, brakes only
AMP = {"amplitude_deg": 120.0}
NEW_KEYS = ("vehicle", "rate_hz", "faults", "sensor_faults")


def _same_run(a: dict, b: dict) -> bool:
    keep = lambda d: {k: v for k, v in d.items() if k != "timing"}   # noqa: E731 - wall clock only
    return json.loads(json.dumps(keep(a), default=float)) == json.loads(json.dumps(keep(b), default=float))


@pytest.fixture(scope="module")
def demo_run():
    """One run of a demo.json block: the uncontrolled car on another vehicle."""
    return simulate("sine-with-dwell", "none", vehicle=VEHICLE, maneuver_params=dict(AMP)).to_dict()


def _demo_page(block_run: dict, monkeypatch) -> tuple[str, list]:
    reran = []

    def spy(run):
        res = rerun(run)
        reran.append((run, res))
        return res
    monkeypatch.setattr(simulate_mod, "rerun", spy)
    monkeypatch.setattr(report_html, "_png", lambda *a, **k: "")    # the figure: its title is the page's
    page = report_html.render({"270": {"amplitude": dict(AMP), "none": block_run}})
    return page, reran


def test_a_demo_page_re_runs_the_recorded_vehicle_and_names_it(demo_run, monkeypatch):
    page, reran = _demo_page(demo_run, monkeypatch)
    assert f"vehicle {VEHICLE}" in page and "assumed" not in page
    (run, res), = reran
    assert res.inputs["vehicle"] == VEHICLE
    assert _same_run(res.to_dict(), demo_run)           # the same closed loop, bit for bit


def test_an_old_demo_json_is_re_run_with_the_default_vehicle_and_says_assumed(demo_run, monkeypatch):
    old = {k: v for k, v in demo_run.items() if k not in NEW_KEYS}
    page, reran = _demo_page(old, monkeypatch)
    assert "vehicle suv-thesis (assumed: not in the JSON)" in page
    (run, res), = reran
    assert res.inputs["vehicle"] == "suv-thesis"
    assert not _same_run(res.to_dict(), demo_run)      # another car: so the test above can tell


def test_a_re_runs_title_names_a_non_default_rate_and_the_faults(tmp_path, monkeypatch):
    path = tmp_path / "run.json"
    assert cli.main(["simulate", "--maneuver", "step-steer", "--vehicle", VEHICLE, "--rate-hz", "100",
                     "--fault", "drop:0x0D0@1.0-1.2", "--sensor-fault", "offset:yaw_rate:2deg/s@2.5",
                     "--json", str(path)]) == 0
    run = json.loads(path.read_text())
    args = (run["maneuver"], run.get("maneuver_params"), run["seed"], run["vehicle"])
    title = run_title(*args, inputs=run)
    assert title == (run_title(*args) + ", gateway 100 Hz, faults drop:0x0D0@1.0-1.2, "
                     "sensor faults offset:yaw_rate:2deg/s@2.5")
    # the defaults say nothing more: a default run's title is as before
    default = {**run, "rate_hz": 200.0, "faults": [], "sensor_faults": []}
    assert run_title(*args, inputs=default) == run_title(*args)
    assert run_title(*args, inputs={}) == run_title(*args)       # an old JSON: nothing recorded
    # what the report shows: the page and the re-run's figure
    monkeypatch.setattr(report_html, "_png", lambda *a, **k: "")
    assert "gateway 100 Hz, faults drop:0x0D0@1.0-1.2, sensor faults" in report_html.render(run)
    fig = plots.run_figure(run)                                   # re-run from the JSON
    assert "gateway 100 Hz" in fig._suptitle.get_text() and "drop:0x0D0@1.0-1.2" in fig._suptitle.get_text()
