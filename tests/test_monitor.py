"""`rcp-gateway monitor` (issue 17 item 4): a receive-only node that shows the bus.

Fed from a recorded lockstep run (with an intervention and a dropped yaw-rate frame), the
state shows what the log holds, cross-checked against the codec decoding the same frames; stale
inputs turn stale, a fault bit shows as a fault, an intervention shows; the textual app renders
it under run_test(); the command replays a log and watches a live udp_multicast bus with a
gateway and the plant in other processes."""
from __future__ import annotations

import asyncio
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.logs.reader import read_log
from rcp_gateway.monitor.feed import BusFeed, LogFeed, ReceiveOnlyBus
from rcp_gateway.monitor.state import MonitorState, view_to_dict
from rcp_gateway.wire.codec import Codec, FrameError

ROOT = Path(__file__).resolve().parents[1]
DROP = (4.5, 4.8)          # 0x0D0 dropped: after the maneuver's interventions


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A lockstep Sine with Dwell (yaw-rate ESC), recorded, with the yaw-rate frame dropped for 0.3 s."""
    d = tmp_path_factory.mktemp("monitor")
    log, out = d / "swd.log", d / "swd.json"
    assert cli.main(["simulate", "--algorithm", "yaw-rate", "--record", str(log), "--json", str(out),
                     "--fault", f"drop:0x0D0@{DROP[0]}-{DROP[1]}"]) == 0
    return {"log": log, "result": json.loads(out.read_text()), "messages": list(read_log(log))}


def _fed(messages, until=None) -> MonitorState:
    state = MonitorState()
    for m in messages:
        if until is not None and m.timestamp > until:
            break
        state.update(m)
    return state


def _decoded(messages, until=None):
    """The codec's own reading of the same frames: last values and counts per frame."""
    codec, last, counts = Codec(), {}, Counter()
    for m in messages:
        if until is not None and m.timestamp > until:
            break
        f = codec.decode(m)
        last[f.name] = dict(f.values)
        counts[f.name] += 1
    return last, counts


def test_the_state_shows_what_the_log_holds(run):
    msgs = run["messages"]
    t_end = msgs[-1].timestamp
    mid = msgs[len(msgs) // 2].timestamp
    for until in (mid, t_end):
        state = _fed(msgs, until)
        view = state.view(until)
        last, counts = _decoded(msgs, until)
        shown = {(f, s): v for f, s, v, _ in view.signals}
        assert shown == {(f, s): v for f, vals in last.items() for s, v in vals.items()}
        assert {r.name: r.count for r in view.frames if r.count} == dict(counts)
        assert view.yaw_rate.value == last["IMU_YawRateAccel"]["yaw_rate"]
        assert view.sideslip.value == last["INS_Reference"]["reference_sideslip"]
        assert [v.value for v in view.target_pressure_bar] == \
            [last["ESC_TgPrs"][f"target_pressure_{w}_bar"] for w in ("fl", "fr", "rl", "rr")]
        assert [v.value for v in view.measured_pressure_bar] == \
            [last["HCU_WheelPressure"][f"wheel_pressure_{w}_bar"] for w in ("fl", "fr", "rl", "rr")]
        assert view.algorithm == "YawRate" and view.rejected == {}
        # the gateway's lateness figures, as its status frames carry them (lockstep: on time)
        lateness = [m for m in msgs if m.arbitration_id == 0x3B0 and m.timestamp <= until]
        assert view.lateness_ms == Codec().decode(lateness[-1]).values["cycle_lateness"] * 1e3
    side = json.loads(Path(str(run["log"]) + ".json").read_text())
    frames = side.get("frames_by_id") or side.get("frame_counts")
    if frames:   # the sidecar's count per ID, as the monitor counted them
        rows = {f"0x{r.frame_id:03X}": r.count for r in view.frames if r.count}
        assert {k.upper().replace("0X", "0x"): v for k, v in frames.items()} == rows
    # whole run: rates at the DBC's cycle times (a lockstep log is exact to a frame)
    rates = {r.name: (r.rate_hz, r.expected_hz) for r in view.frames if r.count}
    for name, (rate, expected) in rates.items():
        assert rate == pytest.approx(expected, rel=0.02), name
    # the gateway's reference and estimates, from GW_Reference (0x3B1); an old log without it:
    # tests/test_reference_frame.py
    ref = last["GW_Reference"]
    assert ref["reference_valid"] == 1 and ref["sideslip_estimate_valid"] == 1    # yaw-rate: both
    assert view.yaw_rate_ref.value == ref["yaw_rate_ref"] and view.yaw_rate_ref.ok
    assert view.sideslip_estimate.value == ref["sideslip_estimate"] and view.sideslip_estimate.ok
    assert view.speed_estimate.value == ref["speed_estimate"] and view.speed_estimate.ok
    # what the wire does not carry is said to be absent, not shown as 0
    assert all(v.state == "absent" for v in view.motor_target_torque + view.motor_torque)


def test_an_intervention_shows(run):
    msgs = run["messages"]
    episode = run["result"]["intervention_episodes"][0]
    t = episode["start"] + 0.5 * episode["duration"]
    view = _fed(msgs, t).view(t)
    assert view.esc_active is True and view.control_mode == "PressureControl"
    wheel = episode["wheels"][0]
    target = dict(zip(("fl", "fr", "rl", "rr"), view.target_pressure_bar))[wheel]
    assert target.ok and target.value > 5.0          # the intervention's wheel is braked
    # activations: GW_EscActive 0 -> 1 edges, counted independently from the codec's decode
    codec, edges, was = Codec(), 0, 0
    for m in msgs:
        if m.arbitration_id == 0x3B0:
            a = codec.decode(m).values["esc_active"]
            edges += a and not was
            was = a
    end = _fed(msgs).view(msgs[-1].timestamp)
    assert end.interventions == edges >= len(run["result"]["intervention_episodes"]) >= 1
    assert end.esc_active is False


def test_a_dropped_input_turns_stale_and_its_fault_bit_shows(run):
    msgs = run["messages"]
    t = DROP[0] + 0.2                                   # 200 ms into the drop: 20 cycles of 0x0D0 missing
    view = _fed(msgs, t).view(t)
    assert view.yaw_rate.state == "stale"
    row = next(r for r in view.frames if r.name == "IMU_YawRateAccel")
    assert row.state == "stale" and row.age_s > 0.15
    assert "fault_yaw_rate_stale" in view.faults        # the gateway's status frame says so
    assert view.steering_wheel_angle.ok                 # the others still come
    after = _fed(msgs).view(msgs[-1].timestamp)
    assert "fault_yaw_rate_stale" not in after.faults and after.yaw_rate.ok
    assert after.faults_seen["fault_yaw_rate_stale"] >= 0.2 / 0.005 * 0.5
    # the log ends: a second later nothing is fresh
    late = _fed(msgs).view(msgs[-1].timestamp + 1.0)
    assert all(r.state in ("stale", "absent") for r in late.frames)
    assert late.status_state == "stale" and not late.yaw_rate.ok


def test_bad_and_foreign_frames_are_counted_not_taken():
    codec, state = Codec(), MonitorState()
    good = codec.message("IMU_YawRateAccel", {"yaw_rate": 0.1, "lateral_accel": 1.0, "longitudinal_accel": 0.0,
                                              "imu_counter": 3}, timestamp=1.0)
    state.update(good)
    bad = can.Message(arbitration_id=0x0D0, data=bytes(good.data[:7]) + bytes([good.data[7] ^ 0xFF]),
                      is_extended_id=False, timestamp=1.05)
    with pytest.raises(FrameError):
        codec.decode(bad)
    state.update(bad)
    state.update(can.Message(arbitration_id=0x6F0, data=b"\xff", is_extended_id=False, timestamp=1.05))
    view = state.view(1.06)
    row = next(r for r in view.frames if r.name == "IMU_YawRateAccel")
    assert row.count == 1 and row.rejected_by_reason == {"bad_crc": 1}
    assert row.age_s == pytest.approx(0.06)             # a rejected frame is not an arrival
    assert view.rejected == {"bad_crc": 1, "unknown_id": 1}
    foreign = next(r for r in view.frames if r.frame_id == 0x6F0)
    assert foreign.state == "foreign" and foreign.count == 1
    assert view.yaw_rate.value == pytest.approx(0.1, abs=1e-4)


def test_the_monitor_never_sends():
    """Receive-only by construction: a feed on a bus never puts a frame on it."""
    channel = f"mon-{os.getpid()}"
    peer = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    feed = BusFeed(MonitorState(), can.Bus(interface="virtual", channel=channel, ignore_config=True)).start()
    try:
        with pytest.raises(can.CanOperationError, match="receive-only"):
            feed.bus.send(can.Message(arbitration_id=0x3A0, data=bytes(8), is_extended_id=False))
        codec = Codec()
        for i in range(20):
            peer.send(codec.command_message((0.0, 1.0, 0.0, 0.0), 0))
            time.sleep(0.005)
        deadline = time.monotonic() + 5
        while feed.view().frames_total < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert peer.recv(timeout=0.3) is None            # nothing came back from the monitor
    finally:
        feed.stop()
        peer.shutdown()
    view = feed.view()
    assert view.frames_total == 20 and view.target_pressure_bar[1].value == pytest.approx(1.0)
    assert isinstance(feed.bus, ReceiveOnlyBus)


def _on_screen(widget) -> str:
    """The characters a widget draws (its lines as the compositor gets them)."""
    from textual.geometry import Region
    return "\n".join(s.text for s in widget.render_lines(Region(0, 0, widget.size.width, widget.size.height)))


def test_the_terminal_app_renders_the_values(run):
    pytest.importorskip("textual")
    from textual.widgets import DataTable, Static

    from rcp_gateway.monitor.app import MonitorApp
    feed = LogFeed(MonitorState(), run["log"], speed=0)
    app = MonitorApp(feed, f"log {run['log']}", refresh_hz=20)

    async def drive():
        async with app.run_test(size=(200, 60)) as pilot:
            deadline = time.monotonic() + 60
            while not feed.done.is_set() and time.monotonic() < deadline:
                await pilot.pause(0.1)
            await pilot.pause(0.3)
            app.refresh_view()
            await pilot.pause()
            frames = app.query_one("#frames", DataTable)
            status_row = frames.get_row("0x3B0GW_Status")
            gateway, vehicle, wheels = (_on_screen(app.query_one(f"#{w}", Static))
                                        for w in ("gateway", "vehicle", "wheels"))
            signals = app.query_one("#signals", DataTable)
            yaw_cell = signals.get_row("IMU_YawRateAccel.yaw_rate")
            await pilot.press("q")
            return status_row, gateway, vehicle, wheels, yaw_cell

    status_row, gateway, vehicle, wheels, yaw_cell = asyncio.run(drive())
    feed.stop()
    view = app.last_view
    counts = Counter(m.arbitration_id for m in run["messages"])
    assert status_row[0] == "0x3B0" and status_row[2] == str(counts[0x3B0])
    assert "YawRate" in gateway and f"ESC activations       {view.interventions} (" in gateway
    assert f"{view.yaw_rate.value * 57.29577951308232:.1f} deg/s" in vehicle
    assert f"{view.yaw_rate_ref.value * 57.29577951308232:.1f} deg/s" in vehicle     # GW_Reference (0x3B1)
    assert "speed estimate (GW)" in vehicle and "no GW_Reference" not in vehicle
    assert f"{view.measured_pressure_bar[0].value:.1f}" in wheels
    assert yaw_cell[1] == f"{view.yaw_rate.value:.4g}"


def test_monitor_log_replays_into_the_view(run, tmp_path, capsys):
    out = tmp_path / "view.json"
    assert cli.main(["monitor", "--log", str(run["log"]), "--speed", "0", "--plain", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    data = json.loads(out.read_text())
    msgs = run["messages"]
    last, counts = _decoded(msgs)
    assert data["frames_total"] == len(msgs) and data["rejected"] == {}
    assert data["yaw_rate"]["value"] == last["IMU_YawRateAccel"]["yaw_rate"]
    assert {f["name"]: f["count"] for f in data["frames"] if f["count"]} == dict(counts)
    assert "GW_Status" in text and "GW_Reference" in text and "yaw rate reference      absent" not in text
    assert data["yaw_rate_ref"] == {"value": last["GW_Reference"]["yaw_rate_ref"], "state": "ok"}
    assert data["speed_estimate"] == {"value": last["GW_Reference"]["speed_estimate"], "state": "ok"}
    # at 40x the 5.9 s log takes about 0.15 s of wall time and shows the same last view
    out2 = tmp_path / "view2.json"
    assert cli.main(["monitor", "--log", str(run["log"]), "--speed", "40", "--plain", "--status-every", "0",
                     "--json", str(out2)]) == 0
    fast = json.loads(out2.read_text())
    assert fast["frames_total"] == len(msgs) and fast["signals"] == data["signals"]


def test_one_line_errors(run, monkeypatch, capsys):
    # textual missing (the optional extra): one line with the fix, before any bus is opened
    # (every textual module hidden: an earlier test may have imported textual.app already)
    for name in [n for n in sys.modules if n == "textual" or n.startswith("textual.")] + ["textual"]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "rcp_gateway.monitor.app", raising=False)
    assert cli.main(["monitor", "--log", str(run["log"]), "--duration", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'rcp-gateway[monitor]'" in err and "--plain" in err
    # no such bus / not a bus name / a missing file: one line each
    for argv, fragment in ((["--channel", "PCAN_USBBUS1"], "not a SocketCAN name"),
                           (["--interface", "socketcan", "--channel", "vcan97"], "cannot open socketcan channel"),
                           (["--log", "/nonexistent.log"], "no such file"),
                           (["--log", str(run["log"]), "--channel", "vcan0"], "not with bus options")):
        assert cli.main(["monitor", "--plain", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and fragment in err, (argv, err)


def _group_and_port() -> tuple[str, int]:
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    return f"239.74.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}", rnd.randint(40_000, 60_000)


def test_monitor_on_a_live_udp_multicast_bus(tmp_path):
    """A gateway and the plant in their processes on udp_multicast, the monitor in a third:
    it sees both nodes' frames at nonzero rates and the gateway's status."""
    group, port = _group_and_port()
    bus = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update(HOME=str(tmp_path), PYTHONPATH=str(ROOT))
    py = [sys.executable, "-m"]
    gw_json, mon_json = tmp_path / "gw.json", tmp_path / "mon.json"
    gateway = subprocess.Popen(py + ["rcp_gateway.cli.main", "run", *bus, "--algorithm", "yaw-rate", "--time-scale", "2",
                                     "--status-every", "0", "--json", str(gw_json)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    monitor = subprocess.Popen(py + ["rcp_gateway.cli.main", "monitor", *bus, "--plain", "--duration", "30",
                                     "--status-every", "0", "--json", str(mon_json)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    try:
        plant = subprocess.run(py + ["sim_plant.cli", "run", *bus, "--maneuver", "sine-with-dwell",
                                     "--amplitude-deg", "270", "--time-scale", "2", "--wait-for-gateway", "60"],
                               capture_output=True, text=True, cwd=ROOT, env=env, timeout=240)
        assert plant.returncode == 0, plant.stderr
        m_out, m_err = monitor.communicate(timeout=120)
    finally:
        gateway.send_signal(signal.SIGTERM)
        g_out, g_err = gateway.communicate(timeout=60)
        if monitor.poll() is None:
            monitor.kill()
    assert monitor.returncode == 0, m_err
    assert gateway.returncode == 0, g_err
    view = json.loads(mon_json.read_text())
    frames = {f["name"]: f for f in view["frames"]}
    assert frames["GW_Status"]["rate_hz"] > 0 and frames["ESC_TgPrs"]["rate_hz"] > 0   # the gateway, still running
    assert frames["IMU_YawRateAccel"]["count"] > 100 and frames["WHL_SPD"]["count"] > 100   # the plant's frames
    assert view["algorithm"] == "YawRate" and view["lateness_ms"] is not None
    timing = json.loads(gw_json.read_text())["timing"]
    # every 0x3A0 / 0x3B0 the monitor saw is one the gateway sent (udp_multicast loops the
    # gateway's own frames back to it, so its frames_foreign_command counts those, not ours)
    assert frames["ESC_TgPrs"]["count"] + frames["GW_Status"]["count"] <= timing["frames_sent"]
    assert view["frames"] and f"udp_multicast channel '{group}'" in m_out
    assert "monitor: cpu priority SCHED_IDLE, nice 19" in m_err     # the gateway's loop goes first
