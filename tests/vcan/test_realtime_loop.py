"""Real time on vcan0: the gateway and the plant as two processes close the loop.

The guest emulates its CPU (TCG) and runs Python several times slower, so both
processes run with the same `--time-scale` (their clocks slowed by the same factor):
the same code path as real time, at an honest slower pace. The factor is printed.
Third-party peer: `candump` sees the gateway's 0x3A0 and status frames.

Nothing here depends on how fast the guest is: the gateway runs until the test stops it
(SIGTERM, after the plant has finished), and the gateway is killed once the test has seen
the maneuver begin on the bus, not after a guessed delay. Each process's log is printed
whatever happens, so a failure in CI shows its reason.
"""
from __future__ import annotations

import json
import signal
import time

from rcp_gateway.wire.bus import BusConfig, open_bus
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.own_frames import gateway_output_ids
from vcan_processes import STARTUP_S, TIME_SCALE, print_logs, start, start_gateway, stop

MANEUVER_WALL_S = 8.0 * TIME_SCALE + 120.0   # ~6 s of simulated time, slowed, plus the evaluation


def _plant(channel, log_path, json_path):
    return start("sim_plant.cli", ["run", "--channel", channel, "--maneuver", "sine-with-dwell",
                                   "--amplitude-deg", "270", "--seed", "3", "--time-scale", str(TIME_SCALE),
                                   "--wait-for-gateway", str(STARTUP_S), "--json", str(json_path)], log_path)


def test_two_processes_close_the_loop_and_the_esc_passes(tmp_path, vcan_channel, candump, record_property):
    dump = candump()
    gw_json, plant_json = tmp_path / "gateway.json", tmp_path / "plant.json"
    gw_log, plant_log = tmp_path / "gateway.txt", tmp_path / "plant.txt"
    gateway = start_gateway(vcan_channel, gw_log, gw_json)
    plant = _plant(vcan_channel, plant_log, plant_json)
    try:
        plant_rc = plant.wait(timeout=STARTUP_S + MANEUVER_WALL_S)
    finally:
        stop(plant)
        gateway_rc = stop(gateway)
        print_logs(plant_log, gw_log)
    assert plant_rc == 0, "sim-plant run failed (its log is above)"
    assert gateway_rc == 0, "rcp-gateway run did not exit cleanly on SIGTERM"
    plant, gw = json.loads(plant_json.read_text()), json.loads(gw_json.read_text())
    print("plant timing", plant["timing"], "\ngateway timing", gw["timing"])
    fm = plant["evaluation"]["fmvss126"]
    record_property("figures", f"time scale {TIME_SCALE:g}; YRR {fm['yaw_rate_ratio_1_00']:.2f}/"
                    f"{fm['yaw_rate_ratio_1_75']:.2f} %, LD {fm['lateral_displacement_m']:.2f} m; "
                    f"interventions {gw['interventions']['yaw-rate']['count']}; plant longest tick "
                    f"{plant['timing']['longest_tick_s'] * 1e3:.1f} ms; gateway {json.dumps(gw['timing'])}")
    # real time was kept at this scale: no tick of the plant covered as much as the HCU's
    # 50 ms command timeout (seen here: 6-13 ms; a catch-up of one preemption is allowed)
    assert plant["timing"]["longest_tick_s"] < 0.05, plant["timing"]
    assert fm["pass"], fm
    assert gw["interventions"]["yaw-rate"]["count"] >= 1
    assert plant["node"]["commands_received"] > 100
    assert plant["max_wheel_pressure_bar"] > 5.0
    frames = dump.frames(10**7, timeout=3.0)   # everything it printed during the run
    ids = {ident for ident, *_ in frames}
    # every frame the DBC's gateway node sends (but 0x3A1: a car without machines)
    assert gateway_output_ids() - {0x3A1} <= ids, "candump must see the gateway's command, status and reference frames"
    # what candump saw of 0x3A0 decodes with our codec, and some of it commands pressure
    codec = Codec()
    commands = [codec.decode_raw(ident, data).values for ident, _, data, _ in frames if ident == 0x3A0]
    assert any(v["control_mode"] == 1 and max(v[k] for k in v if k.startswith("target_")) > 5.0
               for v in commands)


def _wait_for_steering(channel, min_abs_deg, timeout):
    """Block until a steering frame on the bus shows |angle| >= min_abs_deg (the maneuver is on)."""
    codec = Codec()
    deadline = time.monotonic() + timeout
    with open_bus(BusConfig.for_channel(channel)) as bus:
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=1.0)
            if msg is None or msg.arbitration_id != codec.frame_id("SAS_Steering"):
                continue
            angle = codec.decode(msg).values["steering_wheel_angle"]   # rad
            if abs(angle) >= min_abs_deg * 3.141592653589793 / 180.0:
                return True
    return False


def test_killed_gateway_plant_releases(tmp_path, vcan_channel, record_property):
    """SIGKILL the gateway mid-maneuver: the plant's HCU times out and releases to zero."""
    plant_json = tmp_path / "plant.json"
    gw_log, plant_log = tmp_path / "gateway.txt", tmp_path / "plant.txt"
    gateway = start_gateway(vcan_channel, gw_log)
    plant = _plant(vcan_channel, plant_log, plant_json)
    try:
        # kill it while the ESC is braking: in the first half-sine, near its peak
        started = _wait_for_steering(vcan_channel, 200.0, STARTUP_S + MANEUVER_WALL_S)
        gateway.send_signal(signal.SIGKILL)
        gateway.wait(timeout=60)
        plant_rc = plant.wait(timeout=MANEUVER_WALL_S)
    finally:
        stop(plant)
        stop(gateway)
        print_logs(plant_log, gw_log)
    assert started, "the maneuver never started on the bus"
    assert plant_rc == 0
    result = json.loads(plant_json.read_text())
    record_property("figures", f"last command at {result['last_command_t']:.3f} s of {result['simulated_s']:.2f} s; "
                    f"max pressure 0.35 s after it {result['max_pressure_after_command_loss_bar']} bar")
    assert result["node"]["commands_received"] > 10
    assert result["last_command_t"] < result["simulated_s"] - 1.0, "the gateway was not killed mid-run"
    assert result["max_pressure_after_command_loss_bar"] < 1.0, "HCU did not release after the gateway died"
