"""GW_Reference (0x3B1): the gateway's yaw-rate reference, sideslip estimate and speed estimate
for the monitor (display only, not E2E protected), every round(20 ms x rate) cycles.

- the frame against cantools, the real peer (a tool reading our DBC): both directions;
- its period and values in a lockstep run (the active command's diagnostics);
- valid = 0 and values 0 in a safe state (a stopped yaw-rate sensor) and for an algorithm
  without a sideslip estimate (lateral-force);
- the monitor shows the three values from a recorded run, "invalid" for a valid bit 0, and an
  old log without 0x3B1 still works ("absent"; compare and replay's own-frame verdicts too).
"""
from __future__ import annotations

import math

import can
import cantools
import numpy as np
import pytest

from rcp_gateway.lockstep.compare import compare_log
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.monitor.state import MonitorState
from rcp_gateway.monitor.text import format_view, vehicle_lines
from rcp_gateway.wire.codec import REFERENCE_FRAME, Codec, FrameError
from rcp_gateway.wire.ids import GATEWAY_NODE
from rcp_gateway.wire.own_frames import gateway_output_ids, judge_gateway_frames

CODEC = Codec()
REF_ID = CODEC.frame_id(REFERENCE_FRAME)
DEG = math.pi / 180.0
KMH = 1.0 / 3.6
SMALL = {"amplitude_deg": 100, "speed_kph": 50}


def _db():
    return cantools.database.load_file(str(CODEC.dbc_path), strict=True)


def _run(**kw):
    rec = []
    r = simulate("sine-with-dwell", kw.pop("algorithm", "yaw-rate"), bus_listeners=(rec.append,),
                 maneuver_params=kw.pop("maneuver_params", SMALL), **kw)
    return r, rec


def _refs(rec):
    return [(m.timestamp, CODEC.decode(m).values) for m in rec if m.arbitration_id == REF_ID]


# -- the DBC and the codec -----------------------------------------------------------------------
def test_the_frame_in_the_dbc():
    db = _db()
    msg = db.get_message_by_frame_id(REF_ID)
    assert REF_ID == 0x3B1 and msg.name == REFERENCE_FRAME and msg.length == 8 and msg.cycle_time == 20
    assert msg.senders == [GATEWAY_NODE] and "MON" in [n.name for n in db.nodes]
    sigs = {s.name: s for s in msg.signals}
    assert {n: (s.start, s.length, s.is_signed, s.scale, s.unit) for n, s in sigs.items()} == {
        "GW_YawRateRef": (0, 16, True, 0.01, "deg/s"), "GW_SideSlipEst": (16, 16, True, 0.01, "deg"),
        "GW_SpeedEst": (32, 16, False, 0.01, "km/h"), "GW_RefValid": (48, 1, False, 1, None),
        "GW_SideSlipEstValid": (49, 1, False, 1, None)}
    assert all(s.receivers == ["MON"] for s in msg.signals)
    assert not CODEC.is_protected(REFERENCE_FRAME)                 # display only
    text = CODEC.dbc_path.read_text()                              # the DBC's list of protected frames says so
    assert "NOT protected:" in text and "0x3B1 (display only" in text
    assert REF_ID in gateway_output_ids(CODEC)                     # the DBC decides: our own frame


def test_codec_encodes_as_cantools_decodes_and_back():
    db = _db()
    values = {"yaw_rate_ref": -0.61, "sideslip_estimate": 0.052, "speed_estimate": 22.5,
              "reference_valid": 1, "sideslip_estimate_valid": 0}
    msg = CODEC.message(REFERENCE_FRAME, values, 1.0)
    peer = db.decode_message(REF_ID, bytes(msg.data), decode_choices=False)
    assert peer["GW_YawRateRef"] == pytest.approx(-0.61 / DEG, abs=0.005)
    assert peer["GW_SideSlipEst"] == pytest.approx(0.052 / DEG, abs=0.005)
    assert peer["GW_SpeedEst"] == pytest.approx(22.5 / KMH, abs=0.005)
    assert peer["GW_RefValid"] == 1 and peer["GW_SideSlipEstValid"] == 0
    # cantools encodes in the DBC's units, the codec decodes in SI
    data = db.encode_message(REF_ID, {"GW_YawRateRef": 12.34, "GW_SideSlipEst": -3.21, "GW_SpeedEst": 80.0,
                                      "GW_RefValid": 1, "GW_SideSlipEstValid": 1})
    got = CODEC.decode_raw(REF_ID, data).values
    assert got["yaw_rate_ref"] == pytest.approx(12.34 * DEG, abs=0.005 * DEG)
    assert got["sideslip_estimate"] == pytest.approx(-3.21 * DEG, abs=0.005 * DEG)
    assert got["speed_estimate"] == pytest.approx(80.0 * KMH, abs=0.005 * KMH)
    assert got["reference_valid"] == 1 and got["sideslip_estimate_valid"] == 1
    assert CODEC.decode_raw(REF_ID, CODEC.encode(REFERENCE_FRAME, dict(got))).values == got
    # reserved bits (50-63) are rejected, as in every frame of the DBC
    bad = bytearray(data)
    bad[7] |= 0x80
    with pytest.raises(FrameError) as err:
        CODEC.decode_raw(REF_ID, bytes(bad))
    assert err.value.reason == "reserved_bits"


# -- the gateway, in lockstep ---------------------------------------------------------------------
@pytest.mark.parametrize("rate_hz, every", [(200.0, 4), (100.0, 2), (50.0, 1), (75.0, 2)])
def test_period_and_values_in_a_lockstep_run(rate_hz, every):
    r, rec = _run(rate_hz=rate_hz)
    refs = _refs(rec)
    t = np.asarray(r.gateway["t"])
    assert len(t) > 100
    # from the first cycle on, every `every` cycles: round(0.020 x rate)
    assert every == max(1, round(0.020 * rate_hz))
    assert [ts for ts, _ in refs] == [float(x) for x in t[::every]]
    # one per 0x3B0's `every`: the same cycles as the status frame (sent just after it)
    status = [m.timestamp for m in rec if m.arbitration_id == CODEC.frame_id("GW_Status")]
    assert status[::every] == [ts for ts, _ in refs]
    # the values are the active command's diagnostics of that cycle, to the DBC's resolution
    ref_by_t = dict(zip(map(float, t), np.asarray(r.gateway["yaw_rate_ref"])))
    valid = [(ts, v) for ts, v in refs if v["reference_valid"]]
    assert len(valid) > 0.9 * len(refs)
    for ts, v in valid:
        assert v["yaw_rate_ref"] == pytest.approx(ref_by_t[ts], abs=0.0051 * DEG)
        assert v["sideslip_estimate_valid"] == 1                 # yaw-rate ESC: it estimates sideslip
    speeds = [v["speed_estimate"] for _, v in valid]
    assert 40 * KMH < np.median(speeds) < 51 * KMH                # the 50 km/h maneuver's speed
    assert max(abs(v["yaw_rate_ref"]) for _, v in valid) > 5 * DEG


def test_invalid_in_a_safe_state_and_without_an_estimate():
    # the yaw-rate sensor stops at 1.5 s: the gateway goes to the safe state (stale_yaw_rate)
    r, rec = _run(faults=("stop:0x0D0@1.5",))
    refs = _refs(rec)
    before = [v for ts, v in refs if 0.5 < ts < 1.4]
    after = [v for ts, v in refs if ts > 1.6]
    assert before and all(v["reference_valid"] == 1 for v in before)
    assert after and all(v["reference_valid"] == 0 and v["sideslip_estimate_valid"] == 0
                         and v["yaw_rate_ref"] == v["sideslip_estimate"] == v["speed_estimate"] == 0.0
                         for v in after)
    # lateral-force publishes a reference and a speed but no sideslip estimate
    r, rec = _run(algorithm="lateral-force")
    refs = _refs(rec)
    assert refs and all(v["sideslip_estimate_valid"] == 0 and v["sideslip_estimate"] == 0.0 for _, v in refs)
    assert sum(v["reference_valid"] for _, v in refs) > 0.9 * len(refs)


def test_a_diagnostic_missing_or_not_finite_is_invalid():
    from rcp_gateway.algorithms.interface import command, passive_command
    from rcp_gateway.runtime.clock import SimulatedClock
    from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
    from rcp_gateway.wire.codec import ControlMode, SteerState
    from types import MappingProxyType

    bus = can.Bus(interface="virtual", channel="ref-frame-unit")
    try:
        gw = Gateway(bus, CODEC, GatewayConfig(), SimulatedClock())

        def sent(diag, fault=None):
            cmd = (passive_command(fault, diag) if fault else
                   command((0.0,) * 4, ControlMode.PASSIVE, False, SteerState.NEUTRAL, 0.0, None,
                           MappingProxyType(diag)))
            return CODEC.decode(gw._reference_message(cmd, 0.0)).values

        ok = sent({"yaw_rate_ref": 0.2, "speed": 20.0, "sideslip_estimate": -0.01})
        assert ok["reference_valid"] == ok["sideslip_estimate_valid"] == 1
        assert ok["yaw_rate_ref"] == pytest.approx(0.2, abs=1e-4)
        nan = sent({"yaw_rate_ref": math.nan, "speed": 20.0, "sideslip_estimate": -0.01})
        assert nan["reference_valid"] == 0 and nan["speed_estimate"] == 0.0 and nan["sideslip_estimate_valid"] == 1
        missing = sent({"yaw_rate_ref": 0.2, "speed": 20.0})
        assert missing["reference_valid"] == 1 and missing["sideslip_estimate_valid"] == 0
        faulted = sent({"yaw_rate_ref": 0.2, "speed": 20.0, "sideslip_estimate": -0.01}, fault="stale_yaw_rate")
        assert faulted["reference_valid"] == faulted["sideslip_estimate_valid"] == 0
        # beyond the DBC's range: saturated, not a rejected frame in the cycle
        big = sent({"yaw_rate_ref": 10.0, "speed": 200.0, "sideslip_estimate": -3.0})
        lo, hi = CODEC.signal_range("yaw_rate_ref")
        assert big["yaw_rate_ref"] == pytest.approx(hi) and big["speed_estimate"] == pytest.approx(300 * KMH)
        assert big["sideslip_estimate"] == pytest.approx(-90 * DEG)
    finally:
        bus.shutdown()


# -- the monitor and old logs ----------------------------------------------------------------------
def _fed(msgs):
    state = MonitorState(CODEC)
    for m in msgs:
        state.update(m)
    return state, state.view(msgs[-1].timestamp)


def test_the_monitor_shows_the_three_values_from_a_recorded_run():
    r, rec = _run()
    state, view = _fed(rec)
    last = _refs(rec)[-1][1]
    assert view.yaw_rate_ref.ok and view.yaw_rate_ref.value == last["yaw_rate_ref"]
    assert view.sideslip_estimate.ok and view.sideslip_estimate.value == last["sideslip_estimate"]
    assert view.speed_estimate.ok and view.speed_estimate.value == last["speed_estimate"]
    lines = dict(vehicle_lines(view))
    assert lines["yaw rate reference"] == f"{last['yaw_rate_ref'] / DEG:.1f} deg/s".replace("-0.0", "0.0")
    assert lines["speed estimate (GW)"] == f"{last['speed_estimate'] * 3.6:.1f} km/h"
    row = next(f for f in view.frames if f.frame_id == REF_ID)
    assert row.state == "ok" and row.expected_hz == 50.0 and row.rate_hz == pytest.approx(50.0, rel=0.02)
    # lateral-force: the sideslip estimate's valid bit is 0 -> "invalid", not a 0 shown as a value
    r, rec = _run(algorithm="lateral-force")
    state, view = _fed(rec)
    assert view.sideslip_estimate.state == "invalid" and view.sideslip_estimate.value is None
    assert dict(vehicle_lines(view))["sideslip estimate (GW)"] == "invalid"
    assert view.yaw_rate_ref.ok and view.speed_estimate.ok


def test_an_old_log_without_0x3b1_still_works(tmp_path):
    r, rec = _run()
    old = [m for m in rec if m.arbitration_id != REF_ID]          # as a log from before 0x3B1
    state, view = _fed(old)
    assert view.yaw_rate_ref.state == view.sideslip_estimate.state == view.speed_estimate.state == "absent"
    lines = dict(vehicle_lines(view))
    assert lines["yaw rate reference"] == "absent (no GW_Reference 0x3B1)"
    assert lines["speed estimate (GW)"] == "absent (no GW_Reference 0x3B1)"
    assert view.yaw_rate.ok and view.algorithm == "YawRate" and view.rejected == {}
    assert next(f for f in view.frames if f.frame_id == REF_ID).state == "absent"
    assert "GW_Reference" in format_view(view)
    # compare and replay judge the gateway frames the log has; no verdict for the absent one
    path = tmp_path / "old.log"
    with can.CanutilsLogWriter(str(path), channel="vcan0") as w:
        for m in old:
            w.on_message_received(m)
    res = compare_log(path, ("yaw-rate",))
    assert res.aligned_to_status and res.foreign_on_gateway_ids == {}
    assert {v["id"] for v in res.gateway_id_verdicts} == {"0x3A0", "0x3B0"}
    from rcp_gateway.logs.player import own_gateway_ids
    drop, _ = own_gateway_ids(path)
    assert drop == {0x3A0, 0x3B0}


def test_the_reference_frame_is_judged_ours_at_every_gateway_rate():
    # every round(20 ms x rate) cycles: 13.4 ms (74.9 Hz, 1 cycle) .. 26.7 ms (75 Hz, 2 cycles)
    for rate in (50.0, 74.9, 75.0, 200.0, 1000.0):
        every = max(1, round(0.020 * rate))
        frames = [CODEC.message(REFERENCE_FRAME, {s: 0 for s in CODEC.signal_names(REFERENCE_FRAME)},
                                every * k / rate) for k in range(100)]
        v = judge_gateway_frames(frames, CODEC)[REF_ID]
        assert v.ours, (rate, v.reason)
    slow = [CODEC.message(REFERENCE_FRAME, {s: 0 for s in CODEC.signal_names(REFERENCE_FRAME)}, 0.1 * k)
            for k in range(20)]
    assert not judge_gateway_frames(slow, CODEC)[REF_ID].ours
