"""`rcp-gateway study allocation` (studies/allocation.py): the dynamic weights change the
allocation on the in-wheel-motor SUV, measurably, in the closed loop of the plant."""
from __future__ import annotations

import json

import pytest

from rcp_gateway.studies.allocation import Point, allocation_study, format_study, run_point


@pytest.fixture(scope="module")
def runs():
    return {"dynamic": run_point(Point("dynamic", "suv-in-wheel-motors", True)),
            # the dynamic schedule's calm end, held fixed: brake 0.5, machine 0.1
            "calm": run_point(Point("fixed b=0.5 m=0.1", "suv-in-wheel-motors", False, 0.5, 0.1))}


def test_dynamic_weights_change_the_allocation_in_the_loop(runs):
    d, c = runs["dynamic"], runs["calm"]
    print({k: (d[k], c[k]) for k in ("brake_torque_integral_knms", "motor_torque_integral_knms",
                                     "em_energy_kj", "final_speed_kmh")})
    # as the yaw-rate error grows the brake weight falls: more friction braking, less machine
    assert d["brake_torque_integral_knms"] > 1.1 * c["brake_torque_integral_knms"]
    assert d["motor_torque_integral_knms"] < 0.95 * c["motor_torque_integral_knms"]
    assert d["em_recuperated_kj"] != pytest.approx(c["em_recuperated_kj"], rel=0.02)
    for r in (d, c):
        assert r["fmvss126_pass"] and r["em_consumed_kj"] > 0 and r["em_recuperated_kj"] > 0


def test_study_table_and_json(tmp_path):
    out = allocation_study(grid=(0.3,))
    labels = [r["label"] for r in out["rows"]]
    assert labels == ["fixed b=0.3 m=0.3", "dynamic", "brakes only, fixed b=0.3", "brakes only, dynamic"]
    assert out["best_fixed"]["label"] == "fixed b=0.3 m=0.3"
    assert all(r["em_energy_kj"] is None for r in out["brakes_only"])
    text = format_study(out)
    assert "paper var#4 dynamic" in text and "16.1" in text
    # the project's ESC loop (lockstep, gateway + plant): its interventions per point
    esc = {r["label"]: r for r in out["esc_loop"]}
    assert list(esc) == ["ESC dynamic", "ESC fixed b=0.5 m=0.1", "ESC fixed b=0.3 m=0.3",
                         "ESC brakes only, fixed b=0.3", "ESC brakes only, dynamic"]
    assert all(isinstance(r["interventions"], int) and r["interventions"] >= 1 for r in esc.values())
    assert "the project's ESC loop" in text
    # the machines work in the ESC's interventions; the dynamic weights move the split there too
    d, c = esc["ESC dynamic"], esc["ESC fixed b=0.5 m=0.1"]
    assert d["motor_torque_integral_knms"] > 0.1 and c["motor_torque_integral_knms"] > 0.1
    assert d["brake_torque_integral_knms"] > 1.1 * c["brake_torque_integral_knms"]
    assert esc["ESC brakes only, dynamic"]["motor_torque_integral_knms"] == 0.0
    (tmp_path / "s.json").write_text(json.dumps(out))
