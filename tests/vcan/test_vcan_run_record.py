"""`rcp-gateway run --record FILE` against the plant on vcan0 (issue 17): the log of a live
closed loop is complete and readable.

The gateway records while `sim-plant run` drives a Sine with Dwell (both slowed by the same
--time-scale, as in test_realtime_loop.py). Then:
- complete: every frame the plant sent is in the log (the plant's own count), and every frame
  the gateway sent (its count), both directions, with the sidecar saying the file read back
  whole;
- readable: by our LogReader (rcp_gateway.logs.reader) without a structural problem, and by
  python-can's can.LogReader, frame for frame the same;
- the loop is in it: 0x3A0 commands pressure, the plant's measured wheel pressure follows;
- compare on it gives the live run's interventions (the same spans of braking). The recorded
  stamps are the wall clock, N times too slow for a run slowed by --time-scale N: compare
  takes N from the recording's sidecar and runs the log on the plant's own time.

Nothing checks timing. The bus comes from run_loop's arguments, so the same check runs on a
host without vcan over python-can's udp_multicast (`run_loop(..., ["--interface",
"udp_multicast", "--channel", "239.74.163.9"])`).
"""
from __future__ import annotations

import json
from pathlib import Path

import can

from rcp_gateway.lockstep.compare import compare_logs
from rcp_gateway.logs.reader import read_log
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.own_frames import gateway_output_ids
from vcan_processes import STARTUP_S, TIME_SCALE, print_logs, start, stop

MANEUVER_WALL_S = 8.0 * TIME_SCALE + 120.0   # ~6 s of simulated time, slowed, plus the evaluation
GATEWAY_IDS = gateway_output_ids() - {Codec().frame_id("GW_MotorTorque")}   # the DBC's, no machines
STRUCTURAL = ("parse", "dlc_mismatch", "bad_id", "bad_timestamp", "truncated", "corrupt", "empty")
SPAN_TOL_S = 0.1           # 20 gateway cycles: a live cycle grid against the log's, plus scheduling
PLANT_FRAMES = ("WHL_SPD", "SAS_Steering", "IMU_YawRateAccel", "HUB_LateralForce", "HCU_WheelPressure")


def run_loop(tmp_path: Path, bus_args: list[str], time_scale: float = TIME_SCALE,
             startup_s: float = STARTUP_S) -> dict:
    """Gateway (recording) and plant as two processes; the paths and both JSON reports."""
    rec, gw_json, plant_json = tmp_path / "live.log", tmp_path / "gateway.json", tmp_path / "plant.json"
    gw_log, plant_log = tmp_path / "gateway.txt", tmp_path / "plant.txt"
    gateway = start("rcp_gateway.cli.main", [
        "run", *bus_args, "--algorithm", "yaw-rate", "--time-scale", str(time_scale),
        "--status-every", "1", "--record", str(rec), "--json", str(gw_json)], gw_log)
    plant = start("sim_plant.cli", [
        "run", *bus_args, "--maneuver", "sine-with-dwell", "--amplitude-deg", "270", "--seed", "3",
        "--time-scale", str(time_scale), "--wait-for-gateway", str(startup_s), "--json", str(plant_json)], plant_log)
    try:
        plant_rc = plant.wait(timeout=startup_s + 8.0 * time_scale + 120.0)
    finally:
        stop(plant)
        gateway_rc = stop(gateway)
        print_logs(plant_log, gw_log)
    assert plant_rc == 0, "sim-plant run failed (its log is above)"
    assert gateway_rc == 0, "rcp-gateway run did not exit cleanly on SIGTERM"
    return {"record": rec, "gateway": json.loads(gw_json.read_text()), "plant": json.loads(plant_json.read_text()),
            "time_scale": time_scale, "tmp": tmp_path}


def check_recording(run: dict) -> str:
    """Every check of the module docstring; the figures, for the report."""
    rec, gw, plant = run["record"], run["gateway"], run["plant"]
    side = json.loads(Path(str(rec) + ".json").read_text())
    assert side["verification"]["ok"], side["verification"]      # the file read back = what was written
    log = read_log(rec)
    frames = list(log)
    structural = {k: n for k, n in log.problems_by_kind.items() if k in STRUCTURAL}
    assert not structural, (structural, log.problems[:5])
    with can.LogReader(str(rec)) as reader:                         # python-can's own reader
        theirs = [(m.arbitration_id, bytes(m.data)) for m in reader]
    ours = [(m.arbitration_id, bytes(m.data)) for m in frames]
    assert theirs == ours

    # the direction is in the log (candump's R/T): every frame the gateway sent, every one it received
    sent = [m for m in frames if not m.is_rx]
    received = [m for m in frames if m.is_rx]
    assert len(frames) == gw["record"]["frames"] == side["frames_recorded"]
    assert len(sent) == gw["record"]["sent"] == gw["timing"]["frames_sent"] > 100
    assert set(GATEWAY_IDS) <= {m.arbitration_id for m in sent} <= gateway_output_ids()
    assert len(received) == gw["record"]["received"] == gw["timing"]["frames_received"]
    # udp_multicast also hands a node its own frames back (vcan does not): those are no plant frame
    own = gateway_output_ids()
    echoes = [m for m in received if m.arbitration_id in own]
    from_plant = [m for m in received if m.arbitration_id not in own]
    assert len(from_plant) == plant["node"]["frames_sent"] > 1000        # every frame the plant sent
    codec = Codec()
    ids = {m.arbitration_id for m in frames}
    assert {codec.frame_id(n) for n in PLANT_FRAMES} | set(GATEWAY_IDS) <= ids
    # the loop is in the log: commanded pressure, and the plant's measured pressure following it
    cmd = [codec.decode_raw(m.arbitration_id, bytes(m.data)).values for m in sent if m.arbitration_id == 0x3A0]
    hcu_id = codec.frame_id("HCU_WheelPressure")
    hcu = [codec.decode_raw(hcu_id, bytes(m.data)).values for m in from_plant if m.arbitration_id == hcu_id]
    peak_cmd = max(max(v[k] for k in v if k.startswith("target_pressure")) for v in cmd if v["control_mode"] == 1)
    peak_hcu = max(max(v[k] for k in v if k.startswith("wheel_pressure")) for v in hcu)
    assert peak_cmd > 5.0 and peak_hcu > 5.0, (peak_cmd, peak_hcu)

    # compare on it, at the plant's time: the scale from the sidecar (see the docstring)
    scale = run["time_scale"]
    assert side["configuration"]["time_scale"] == scale
    if echoes:
        # udp_multicast's echoes are no frames of a real bus: a copy without them, whose time
        # scale (no sidecar) is given
        target = run["tmp"] / "live-without-echoes.log"
        with can.Logger(str(target)) as out:
            for m in frames:
                if not (m.is_rx and m.arbitration_id in own):
                    out.on_message_received(m)
        compared = compare_logs([target], ("yaw-rate",), time_scale=scale)["logs"][0]
        assert compared["time_scale_from"] == "given"
    else:
        compared = compare_logs([rec], ("yaw-rate",))["logs"][0]
        assert (compared["time_scale"], compared["time_scale_from"]) == (scale, "sidecar"), compared["time_scale_from"]
    offline = compared["algorithms"]["yaw-rate"]
    live = gw["interventions"]["yaw-rate"]
    figures = (f"time scale {scale:g}; frames {len(frames)} (received {len(from_plant)} = plant sent "
               f"{plant['node']['frames_sent']}, echoes {len(echoes)}, sent {len(sent)}); problems {dict(log.problems_by_kind)}; "
               f"peak commanded {peak_cmd:.1f} bar, HCU {peak_hcu:.1f} bar; interventions live {live['count']} "
               f"(coverage {live['coverage']:.4f}) / compare {offline['interventions']} (activations "
               f"{offline['intervention_counts']['activations']}, coverage {offline['coverage']:.4f}, "
               f"{offline['status']})")
    assert live["count"] >= 1 and offline["interventions"] >= 1, figures
    # The same interventions: the same spans of braking, on each side's own clock from its first
    # episode. Counts alone are not compared: two episodes closer than the counter's merge gap
    # (0.2 s) are one, and a gap that is 0.2 s within a cycle's rounding joins on one side and
    # not on the other (host, udp_multicast, scale 8: live 4 / compare 3, spans equal to 5 ms).
    a, b = _spans(live["episodes"]), _spans(offline["episodes"])
    figures += f"; braking spans live {a} / compare {b}"
    print(figures)
    assert len(a) == len(b), figures
    for (s1, e1), (s2, e2) in zip(a, b):
        assert abs(s1 - s2) <= SPAN_TOL_S and abs(e1 - e2) <= SPAN_TOL_S, figures
    return figures


def _spans(episodes, join_s: float = 0.3) -> list[tuple[float, float]]:
    """(start, end) of the braking, from the first episode's start, joined across gaps < join_s."""
    t0 = episodes[0]["start"]
    spans: list[list[float]] = []
    for e in episodes:
        start, end = e["start"] - t0, e["start"] - t0 + e["duration"]
        if spans and start - spans[-1][1] < join_s:
            spans[-1][1] = max(spans[-1][1], end)
        else:
            spans.append([start, end])
    return [(round(x, 3), round(y, 3)) for x, y in spans]


def test_run_record_against_the_plant_writes_a_complete_readable_log(tmp_path, vcan_channel, record_property):
    figures = check_recording(run_loop(tmp_path, ["--channel", vcan_channel]))
    record_property("figures", figures)
