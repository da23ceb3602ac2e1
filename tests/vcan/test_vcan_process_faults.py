"""Process faults on vcan0: the gateway restarted, the interface taken down and up again.

(The gateway killed for good, and the HCU releasing, is test_realtime_loop.py's.)

Both processes run with the same --time-scale (the guest emulates its CPU, see
test_realtime_loop.py). The plant drives a steering table: straight for LEAD_S simulated
seconds, then a 270 deg Sine with Dwell; the fault is made during the straight part, so
after it the ESC has something to do. A recorder thread in this process keeps every frame
on the bus with its arrival time; the checks are on that, in order, and on the gateway's
own report (stderr, --json). Nothing waits a guessed time for an event: only the outage
length is chosen. Logs are printed whatever happens.
"""
from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import threading
import time

import can
import pytest

from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.interface import INPUT_FAULTS
from rcp_gateway.wire.bus import BusConfig, open_bus
from rcp_gateway.wire.codec import COMMAND_FRAME, STATUS_FRAME, WHEELS, Codec
from vcan_processes import STARTUP_S, TIME_SCALE, print_logs, start, start_gateway, stop

CODEC = Codec()
CMD_ID, STATUS_ID = CODEC.frame_id(COMMAND_FRAME), CODEC.frame_id(STATUS_FRAME)
STEER_ID = CODEC.frame_id("SAS_Steering")


# -- helpers ------------------------------------------------------------------------------------
def _ip(*args):
    proc = subprocess.run(["ip", "link", *args], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, f"ip link {' '.join(args)}: {proc.stderr}"


def _swd_csv(path, lead_s):
    """Straight for lead_s, then FMVSS 126 Sine with Dwell 270 deg, then 1 s straight."""
    from sim_plant.maneuvers import SineWithDwellSteer
    steer = SineWithDwellSteer(math.radians(270.0), lead_s)
    n = int(round((lead_s + 1 / 0.7 + 0.5 + 1.0) / 0.01))
    with open(path, "w") as f:
        f.write("time_s,steering_wheel_angle_deg\n")
        for k in range(n + 1):
            t = k * 0.01
            f.write(f"{t:.3f},{math.degrees(float(steer(t))):.3f}\n")
    return lead_s + 1 / 0.7 + 0.5 + 1.0






def _plant(channel, csv_path, log_path, json_path):
    return start("sim_plant.cli", ["run", "--channel", channel, "--maneuver", "csv", "--steering-csv",
                                    str(csv_path), "--seed", "3", "--time-scale", str(TIME_SCALE),
                                    "--wait-for-gateway", str(STARTUP_S), "--json", str(json_path)], log_path)






def _cpu_s(pid):
    """User + system CPU seconds of a process so far."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class BusRecorder:
    """Every frame on the channel, (monotonic arrival time, can.Message), from a thread that
    outlives the interface going down (its recv raises once, then times out)."""

    def __init__(self, channel, ids=(CMD_ID, STATUS_ID, STEER_ID)):
        # a kernel filter keeps only what the checks read: under TCG every frame Python
        # receives costs the plant and the gateway CPU time
        self.bus = can.Bus(interface="socketcan", channel=channel,
                           can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
        self.frames: list[tuple[float, can.Message]] = []
        _DECODED.clear()                 # ids of an earlier test's messages may be reused
        self.errors: list[tuple[float, int | None]] = []
        self._stop = False
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            try:
                msg = self.bus.recv(timeout=0.2)
            except can.CanError as err:
                self.errors.append((time.monotonic(), getattr(err, "error_code", None)))
                continue
            if msg is not None:
                with self._lock:
                    self.frames.append((time.monotonic(), msg))

    def snapshot(self, t0=-math.inf, t1=math.inf):
        with self._lock:
            return [(t, m) for t, m in self.frames if t0 <= t < t1]

    def wait_for(self, pred, timeout, after=-math.inf):
        """Arrival time of the first frame after `after` that satisfies pred(msg), else None.
        Looks at each frame once: under TCG a rescan of the whole list would eat the CPU."""
        deadline = time.monotonic() + timeout
        i = 0
        while time.monotonic() < deadline:
            with self._lock:
                new = self.frames[i:]
            i += len(new)
            for t, m in new:
                if t >= after and pred(m):
                    return t
            time.sleep(0.2)
        return None

    def stop(self):
        self._stop = True
        self._thread.join(timeout=10)
        self.bus.shutdown()


_DECODED: dict[int, dict] = {}   # id(msg) -> values; the recorder keeps the messages alive


def _values(msg):
    v = _DECODED.get(id(msg))
    if v is None:
        v = _DECODED[id(msg)] = CODEC.decode(msg).values   # once: cantools is slow under TCG
    return v


def _fresh(msg):
    """A gateway status frame without an input or bus fault (overruns aside: TCG)."""
    if msg.arbitration_id != STATUS_ID:
        return False
    v = _values(msg)
    return not any(v[k] for k in v if k.startswith("fault_") and k != "fault_overrun")


# The gateways here run the yaw-rate ESC (start_gateway's default). A status bit stops it only
# if a fault reported by that bit concerns an input it requires: the hub forces going stale do
# not (declared inputs; tests/test_declared_inputs.py), so the ESC may and does keep braking then
# (seen after the outage in the CI guest: fault_hub_force_stale with 39 bar commanded). A bit
# shared by several faults (e2e, implausible, inconsistent) counts if any of them concerns it.
_REQUIRED = frozenset(make_controller("yaw-rate").required_inputs)
_BLOCKING_BITS = frozenset(f.status_bit for f in INPUT_FAULTS.values() if f.inputs & _REQUIRED)


def _input_fault(values):
    """The status frame reports a fault of an input the yaw-rate ESC requires."""
    return any(values[k] for k in values if k in _BLOCKING_BITS and k != "fault_bus_error")


def _passive(values):
    return values["control_mode"] == 0 and all(values[f"target_pressure_{w}_bar"] == 0.0 for w in WHEELS)


def _check_resumes_passive_then_active(frames, label):
    """frames: the gateway's 0x3A0/0x3B0 from its (re)start, in order. Returns the arrival
    times (first frame, first fresh status, first pressure command)."""
    ours = [(t, m.arbitration_id, _values(m)) for t, m in frames if m.arbitration_id in (CMD_ID, STATUS_ID)]
    assert ours, f"{label}: no frames from the gateway"
    first_cmd = next(v for _, i, v in ours if i == CMD_ID)
    assert _passive(first_cmd), f"{label}: first command not passive: {first_cmd}"
    fresh = next((t for t, i, v in ours if i == STATUS_ID and not _input_fault(v) and not v["fault_bus_error"]), None)
    assert fresh is not None, f"{label}: the gateway never reported fresh inputs"
    active = [t for t, i, v in ours if i == CMD_ID and v["control_mode"] == 1]
    assert active, f"{label}: the ESC never commanded pressure"
    assert active[0] > fresh, f"{label}: pressure commanded before the inputs were fresh"
    # passive whenever the status frame of the same cycle reports an input fault
    last_cmd = None
    for _, i, v in ours:
        if i == CMD_ID:
            last_cmd = v
        elif _input_fault(v) and last_cmd is not None:
            assert _passive(last_cmd), f"{label}: pressure commanded while an input was stale: {v}"
    return ours[0][0], fresh, active[0]


# -- python-can's socketcan bus on link down / up / delete: what the gateway relies on -----------
def test_python_can_socketcan_on_interface_down_up_and_recreate(vcan_channel):
    ch = vcan_channel
    msg = can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)
    buses = [open_bus(BusConfig.for_channel(ch)) for _ in range(2)]
    tx, rx = buses

    def recv_errors(bus, n=3):
        errs = []
        for _ in range(n):
            try:
                bus.recv(timeout=0.2)
            except can.CanOperationError as err:
                errs.append(err.error_code)
        return errs

    try:
        _ip("set", ch, "down")
        for _ in range(2):   # every send fails at once, whatever the timeout
            with pytest.raises(can.CanOperationError) as info:
                tx.send(msg, timeout=0.0)
            assert info.value.error_code == errno.ENETDOWN
        assert recv_errors(rx) == [errno.ENETDOWN]     # reported once, then recv just times out
        late = open_bus(BusConfig.for_channel(ch))      # opening a down interface works ...
        buses.append(late)
        assert recv_errors(late) == [errno.ENETDOWN]    # ... and says so once
        _ip("set", ch, "up")
        tx.send(msg, timeout=0.0)                       # the same sockets work again: no reopen needed
        for bus in (rx, late):
            got = bus.recv(timeout=5.0)
            assert got is not None and got.arbitration_id == 0x123
        _ip("del", ch)
        with pytest.raises(can.CanOperationError) as info:
            tx.send(msg, timeout=0.0)
        assert info.value.error_code == errno.ENXIO
        assert recv_errors(rx) == [errno.ENODEV]
        with pytest.raises(can.CanInitializationError):
            open_bus(BusConfig.for_channel(ch))
        _ip("add", "dev", ch, "type", "vcan")
        _ip("set", "up", ch)
        with pytest.raises(can.CanOperationError) as info:   # the old socket stays unbound: reopen
            tx.send(msg, timeout=0.0)
        assert info.value.error_code == errno.ENXIO
        new_tx, new_rx = open_bus(BusConfig.for_channel(ch)), open_bus(BusConfig.for_channel(ch))
        buses += [new_tx, new_rx]
        new_tx.send(msg)
        got = new_rx.recv(timeout=5.0)
        assert got is not None and got.arbitration_id == 0x123
    finally:
        if not os.path.exists(f"/sys/class/net/{ch}"):
            subprocess.run(["ip", "link", "add", "dev", ch, "type", "vcan"], timeout=30)
        subprocess.run(["ip", "link", "set", "up", ch], timeout=30)
        for bus in buses:
            bus.shutdown()


# -- the gateway restarted while the plant drives on -----------------------------------------------
RESTART_LEAD_S = 16.0  # simulated s of straight driving (128 s wall): covers the restart (14-22 s measured last round; > 64 s once in a guest on a busy host this round, start-up grew) with room


def test_restarted_gateway_resumes_passive_until_inputs_are_fresh_then_active(tmp_path, vcan_channel,
                                                                               record_property):
    csv = tmp_path / "steer.csv"
    duration = _swd_csv(csv, RESTART_LEAD_S)
    logs = [tmp_path / n for n in ("plant.txt", "gateway_1.txt", "gateway_2.txt")]
    plant_json, gw1_json, gw2_json = tmp_path / "plant.json", tmp_path / "gw1.json", tmp_path / "gw2.json"
    rec = BusRecorder(vcan_channel)
    first = second = plant = None
    t0 = time.monotonic()
    try:
        first = start_gateway(vcan_channel, logs[1], gw1_json)
        plant = _plant(vcan_channel, csv, logs[0], plant_json)
        # the first gateway closed the loop: fresh inputs from the running plant
        assert rec.wait_for(_fresh, STARTUP_S * 2) is not None, "the first gateway never had fresh inputs"
        t_loop = time.monotonic()
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
        t_kill = time.monotonic()
        t_start2 = time.monotonic()
        second = start_gateway(vcan_channel, logs[2], gw2_json)
        assert rec.wait_for(lambda m: m.arbitration_id == CMD_ID, STARTUP_S, after=t_kill) is not None, \
            "the restarted gateway sent nothing"
        plant_rc = plant.wait(timeout=STARTUP_S + duration * TIME_SCALE + 120)
        t_plant = time.monotonic()
        second_rc = stop(second)
    finally:
        for p in (plant, second, first):
            stop(p)
        rec.stop()
        print_logs(*logs)
    assert plant_rc == 0, "sim-plant run failed (its log is above)"
    assert second_rc == 0, "the restarted gateway did not exit cleanly on SIGTERM"
    before, after = rec.snapshot(t1=t_kill), rec.snapshot(t0=t_kill)
    assert all(_values(m)["control_mode"] == 0 for _, m in before if m.arbitration_id == CMD_ID), \
        "the first gateway was not killed during the straight lead-in"
    t_first, t_fresh, t_active = _check_resumes_passive_then_active(after, "restarted gateway")
    status = [_values(m) for _, m in after if m.arbitration_id == STATUS_ID]
    # a new process from its first cycle on. Whether that cycle already has fresh inputs depends
    # on how long the bus was open before it: frames of the last timeout (45 ms of the gateway's
    # clock, 4 in sequence for E2E) queued meanwhile are fresh and may be used (run_realtime opens
    # the bus, then builds the Gateway: in the TCG guest that took long enough for it once the
    # controllers and checks of this round were added). What must hold is checked above:
    # passive in every cycle whose status reports an input fault, active only after fresh inputs.
    assert status[0]["cycle_counter"] == 1, f"the restarted gateway's first status frame: {status[0]}"
    first_cycle = "inputs stale" if _input_fault(status[0]) else "inputs already fresh"
    # it was fresh before the maneuver began: the restart fitted in the lead-in
    t_steer = next(t for t, m in after if m.arbitration_id == STEER_ID
                   and abs(_values(m)["steering_wheel_angle"]) > math.radians(20))
    assert t_fresh < t_steer, f"restart took longer than the {RESTART_LEAD_S} s lead-in: raise RESTART_LEAD_S"
    gw2, result = json.loads(gw2_json.read_text()), json.loads(plant_json.read_text())
    assert gw2["interventions"]["yaw-rate"]["count"] >= 1
    assert gw2["timing"]["bus_down"] == 0
    assert result["max_wheel_pressure_bar"] > 5.0
    record_property("figures", f"time scale {TIME_SCALE:g}; restart: first cycle {first_cycle}; first frame {t_first - t_start2:.1f} s "
                    f"after exec, fresh inputs {t_fresh - t_first:.2f} s after its first frame, "
                    f"first pressure command {t_active - t_fresh:.1f} s after that (maneuver); plant longest "
                    f"tick {result['timing']['longest_tick_s'] * 1e3:.1f} ms; wall: loop closed {t_loop - t0:.0f} s "
                    f"after start, plant done {t_plant - t_loop:.0f} s later, checks {time.monotonic() - t_plant:.0f} s")


# -- the interface taken down and brought back up ---------------------------------------------------
OUTAGE_LEAD_S = 2.5    # simulated s of straight driving (20 s wall): covers outage (4 s) + reconnect (~1 s)
OUTAGE_WALL_S = 4.0    # how long vcan0 stays down (0.5 s of gateway time at scale 8)


def test_bus_down_then_up_gateway_goes_safe_and_reconnects_by_itself(tmp_path, vcan_channel, record_property):
    csv = tmp_path / "steer.csv"
    duration = _swd_csv(csv, OUTAGE_LEAD_S)
    logs = [tmp_path / "plant.txt", tmp_path / "gateway.txt"]
    plant_json, gw_json = tmp_path / "plant.json", tmp_path / "gw.json"
    rec = BusRecorder(vcan_channel)
    gateway = plant = None
    upped = False
    t0 = time.monotonic()
    try:
        gateway = start_gateway(vcan_channel, logs[1], gw_json)
        plant = _plant(vcan_channel, csv, logs[0], plant_json)
        assert rec.wait_for(_fresh, STARTUP_S * 2) is not None, "the gateway never had fresh inputs"
        t_loop = time.monotonic()
        cpu0 = _cpu_s(gateway.pid)
        t_down = time.monotonic()
        _ip("set", vcan_channel, "down")
        time.sleep(OUTAGE_WALL_S)
        cpu_share = (_cpu_s(gateway.pid) - cpu0) / (time.monotonic() - t_down)
        alive_while_down = gateway.poll() is None
        _ip("set", vcan_channel, "up")
        upped = True
        t_up = time.monotonic()
        t_back = rec.wait_for(_fresh, 60.0, after=t_up)
        plant_rc = plant.wait(timeout=STARTUP_S + duration * TIME_SCALE + 120)
        t_plant = time.monotonic()
        gateway_rc = stop(gateway)
    finally:
        if not upped:
            subprocess.run(["ip", "link", "set", vcan_channel, "up"], timeout=30)
        for p in (plant, gateway):
            stop(p)
        rec.stop()
        print_logs(*logs)
    assert alive_while_down, "the gateway died when the interface went down"
    assert t_back is not None, "the gateway did not come back to fresh inputs after the interface returned"
    assert plant_rc == 0, "sim-plant run failed (its log is above)"
    assert gateway_rc == 0, "rcp-gateway run did not exit cleanly on SIGTERM"
    # no busy loop while down: a spinning loop would take a whole CPU
    assert cpu_share < 0.5, f"gateway used {cpu_share:.0%} of a CPU while the bus was down"
    log = logs[1].read_text(errors="replace")
    assert f"bus {vcan_channel} down (" in log and "Network is down" in log, "the outage was not reported"
    assert f"bus {vcan_channel} back after" in log, "the return was not reported"
    assert "(DOWN)" in log and "fault=bus_down" in log, "the status line did not show the outage"
    t = json.loads(gw_json.read_text())["timing"]
    period_wall = TIME_SCALE / t["rate_hz"]
    assert t["bus_down"] == 1
    # the loop kept its rate while down (one cycle a period), each in the named safe state
    assert 0.5 * OUTAGE_WALL_S / period_wall <= t["faults"]["bus_down"] <= 3 * (OUTAGE_WALL_S + 8.0) / period_wall
    # nothing sent while down but one probe per reopened bus (plus the send that found it down)
    assert t["bus_reopens"] >= 1 and 1 <= t["send_errors"] <= t["bus_reopens"] + 2
    after = rec.snapshot(t0=t_up)
    _, t_fresh, t_active = _check_resumes_passive_then_active(after, "after the outage")
    first_status = next(_values(m) for _, m in after if m.arbitration_id == STATUS_ID)
    assert first_status["fault_bus_error"] == 1, "the first status frame after the outage does not name it"
    plant_result = json.loads(plant_json.read_text())
    assert plant_result["node"]["send_errors"] > 0          # the plant was cut off too, and drove on
    record_property("figures", f"time scale {TIME_SCALE:g}; outage {OUTAGE_WALL_S:g} s wall: gateway CPU "
                    f"{cpu_share:.0%} while down, {t['faults']['bus_down']} cycles in bus_down, send errors "
                    f"{t['send_errors']}, reopens {t['bus_reopens']}; fresh inputs {t_fresh - t_up:.2f} s "
                    f"after `up`; recorder recv errors {[e for _, e in rec.errors]}; wall: loop closed "
                    f"{t_loop - t0:.0f} s after start, plant done {t_plant - t_loop:.0f} s later, checks "
                    f"{time.monotonic() - t_plant:.0f} s")
