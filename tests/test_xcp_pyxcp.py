"""pyxcp, unmodified, as the XCP master of the lockstep gateway (python-can virtual bus).

The gateway and the plant run in lockstep in this thread; pyxcp runs in its own threads
(as it does against any ECU) on the same in-process bus. The lockstep clock is paced to
at most PACE x wall time so the master's commands meet the maneuver where the test wants
them; the results do not depend on the pacing (the clock is simulated).
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pyxcp.daq_stim import DaqList

from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.xcp import XcpConfig
from rcp_gateway.xcp.pyxcp_master import DaqCollector, download_float, lost_packets, open_master, upload_float

PACE = 2.0            # simulated seconds per wall second, at most
SWD = {"amplitude_deg": 270}
CFG = XcpConfig()


def _pacer(box, pace=PACE):
    """tick hook: keeps the simulated clock behind pace x wall time; hands the gateway out."""
    state = {"wall0": None}

    def hook(t, node, gateway):
        box.setdefault("gateway", gateway)
        if state["wall0"] is None:
            state["wall0"] = time.perf_counter() - t / pace
        ahead = t / pace - (time.perf_counter() - state["wall0"])
        if ahead > 0.002:
            time.sleep(ahead)
    return hook


def _wait_for(box, t_min, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        gw = box.get("gateway")
        if gw is not None and gw.clock.now() >= t_min:
            return gw
        time.sleep(0.002)
    raise TimeoutError(f"simulation did not reach t = {t_min} s")


def _run_with_master(channel, job, **kw):
    """simulate() with XCP in this thread, `job(box)` (the master) in another; both results."""
    box, out = {}, {}

    def master():
        try:
            out["master"] = job(box)
        except BaseException as err:          # re-raised in the test thread
            out["error"] = err

    th = threading.Thread(target=master, daemon=True)
    th.start()
    result = simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD, xcp=CFG, channel=channel,
                      tick_hooks=(_pacer(box),), **kw)
    th.join(timeout=30)
    if "error" in out:
        raise out["error"]
    return result, out["master"]


def _commands(result):
    g = result.gateway
    return np.column_stack([g[f"target_pressure_{w}_bar"] for w in ("fl", "fr", "rl", "rr")])


def test_pyxcp_reads_the_id_uploads_a_gain_and_a_download_acts_from_the_next_cycle():
    def job(box):
        gw = _wait_for(box, 0.2)
        reg = gw.xcp.registry
        c = reg.by_name["gains.max_yaw_moment"]
        with open_master(channel, "virtual", CFG) as m:
            m.connect()
            ident = m.identifier(0)
            status = m.getStatus()
            before = upload_float(m, c.address)
            _wait_for(box, 1.5)                       # inside the intervention (1.08-2.99 s)
            download_float(m, c.address, 100.0)
            after = upload_float(m, c.address)
            m.disconnect()
        return {"ident": ident, "before": before, "after": after, "status": status}

    channel = "xcp-test-calibrate"
    result, got = _run_with_master(channel, job)
    assert got["ident"] == "rcp-gateway 0.1.0 yaw-rate"
    assert got["before"] == 15000.0                   # the default, read from the running controller
    assert got["after"] == 100.0
    changes = result.xcp["calibration_changes"]
    assert [(c["name"], c["old"], c["new"]) for c in changes] == [("gains.max_yaw_moment", 15000.0, 100.0)]
    k = changes[0]["cycle"]
    assert 1.5 <= result.gateway["t"][k] < 2.5

    baseline = simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD)

    def stage_at_k(t, node, gateway):   # the same change through the Python API, at the same boundary
        if gateway.counters.cycles == k and not gateway.xcp.registry.changes and not gateway.xcp.registry.pending:
            gateway.xcp.registry.stage({"gains.max_yaw_moment": 100.0})
    # the API change is staged straight for cycle k (no trial: the download's trial ran before k)
    reference = simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD, xcp=XcpConfig(trial_writes=False),
                         tick_hooks=(stage_at_k,))
    assert reference.xcp["calibration_changes"][0]["cycle"] == k

    ours, base, ref = _commands(result), _commands(baseline), _commands(reference)
    np.testing.assert_array_equal(ours, ref)          # XCP download == API change at cycle k, bit for bit
    np.testing.assert_array_equal(ours[:k], base[:k])  # nothing changed before the boundary
    differs = np.nonzero(np.any(ours != base, axis=1))[0]
    assert differs[0] == k, "the new gain must act in the first cycle after the download, not later"
    dem = result.gateway["yaw_moment_demand"]
    assert np.all(np.abs(dem[k:]) <= 100.0 + 1e-9) and np.max(np.abs(dem[:k])) > 100.0
    print(f"download applied at cycle {k} (t = {result.gateway['t'][k]:.3f} s); first differing command: cycle {differs[0]}")


def test_pyxcp_downloads_a_blended_allocation_weight_on_the_motor_car_and_it_acts_at_the_boundary():
    """The blended allocation's weights (brakes + machines) are characteristics too on a car with
    machines: a pyxcp download of blending.motor_weight inside the intervention acts in the first
    cycle after it (0x3A0 or 0x3A1), as the same change through the Python API does."""
    car = "suv-in-wheel-motors"

    def job(box):
        gw = _wait_for(box, 0.2)
        c = gw.xcp.registry.by_name["blending.motor_weight"]
        with open_master(channel, "virtual", CFG) as m:
            m.connect()
            before = upload_float(m, c.address)
            _wait_for(box, 1.5)                       # inside the intervention
            download_float(m, c.address, 1.5)
            after = upload_float(m, c.address)
            m.disconnect()
        return {"before": before, "after": after}

    def listener(frames):
        return lambda msg: frames.append((msg.arbitration_id, bytes(msg.data), msg.timestamp)) \
            if msg.arbitration_id in (0x3A0, 0x3A1) else None

    channel = "xcp-test-calibrate-blending"
    ours_f, base_f, ref_f = [], [], []
    result, got = _run_with_master(channel, job, vehicle=car, bus_listeners=(listener(ours_f),))
    assert (got["before"], got["after"]) == (pytest.approx(0.1), 1.5)
    changes = result.xcp["calibration_changes"]
    assert [(c["name"], c["new"]) for c in changes] == [("blending.motor_weight", 1.5)]
    k = changes[0]["cycle"]
    t_k = result.gateway["t"][k]
    simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD, vehicle=car, bus_listeners=(listener(base_f),))

    def stage_at_k(t, node, gateway):
        if gateway.counters.cycles == k and not gateway.xcp.registry.changes and not gateway.xcp.registry.pending:
            gateway.xcp.registry.stage({"blending.motor_weight": 1.5})
    simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD, vehicle=car, xcp=XcpConfig(trial_writes=False),
             tick_hooks=(stage_at_k,), bus_listeners=(listener(ref_f),))
    assert ours_f == ref_f                             # XCP download == API change at cycle k, bit for bit
    first = next(i for i, (a, b) in enumerate(zip(ours_f, base_f)) if a != b)
    assert t_k <= ours_f[first][2] < t_k + 0.005, (ours_f[first], t_k)


def test_pyxcp_daq_list_at_the_cycle_rate_loses_no_packet():
    names = [("gateway.cycle_counter", "U16"), ("state.yaw_rate_ref", "F32"), ("state.yaw_rate_error", "F32"),
             ("output.target_pressure_fl_bar", "F32"), ("state.intervention", "F32")]

    def job(box):
        gw = _wait_for(box, 0.05)
        reg = gw.xcp.registry
        addr = {m.name: m.address for m in reg.measurements}
        daq = DaqList(name="esc", event_num=0, stim=False, enable_timestamps=False,
                      measurements=[(n, addr[n], 0, t) for n, t in names], priority=0, prescaler=1)
        collector = DaqCollector([daq])
        with open_master(channel, "virtual", CFG, policy=collector) as m:
            m.connect()
            collector.setup()
            collector.start()
            t_start = gw.clock.now()
            _wait_for(box, 4.0)
            collector.stop()
            t_stop = gw.clock.now()
            m.disconnect()
        return {"rows": collector.snapshot(0), "t": (t_start, t_stop)}

    channel = "xcp-test-daq"
    result, got = _run_with_master(channel, job)
    rows = got["rows"]
    counters = [int(v["gateway.cycle_counter"]) for _, v in rows]
    received, lost = lost_packets(counters)
    span = got["t"][1] - got["t"][0]
    print(f"DAQ: {received} rows in {span:.2f} s of gateway time ({received / span:.0f} per s), lost {lost}; "
          f"xcp counters {result.xcp['counters']}")
    assert lost == 0
    assert received >= 0.9 * span * 200.0            # one row per 5 ms cycle
    # the rows are the gateway's own values of those cycles
    g = result.gateway
    by_cycle = {c: v for c, v in zip(counters, (v for _, v in rows))}
    hits = 0
    for c, v in by_cycle.items():
        i = c - 1                                      # counter is sampled after the cycle is counted
        if 0 <= i < len(g["t"]):
            assert v["output.target_pressure_fl_bar"] == pytest.approx(g["target_pressure_fl_bar"][i], rel=1e-6, abs=1e-4)
            hits += 1
    assert hits > 100
    assert max(v["state.intervention"] for _, v in rows) == 1.0          # the intervention was measured while it ran
    assert result.xcp["counters"]["tx_dropped"] == 0


def test_run_serves_xcp_in_real_time_and_refuses_calibration_while_a_fault_is_active(tmp_path):
    """`rcp-gateway run --xcp` on a virtual bus with no sensors: the gateway is in its safe state
    (inputs stale), so pyxcp's download is refused with ERR_ACCESS_DENIED and nothing changes;
    DAQ runs at the cycle rate in real time; the refusal is in the run's JSON."""
    import json

    from rcp_gateway.cli import main as cli
    from rcp_gateway.xcp.registry import Registry
    from rcp_gateway.algorithms import make_controller
    reg = Registry(make_controller("yaw-rate"))
    c = reg.by_name["gains.response_time"]
    counter = next(m.address for m in reg.measurements if m.name == "gateway.cycle_counter")
    out = {}

    def job():
        try:
            time.sleep(0.8)
            daq = DaqList(name="c", event_num=0, stim=False, enable_timestamps=False,
                          measurements=[("gateway.cycle_counter", counter, 0, "U32")], priority=0, prescaler=1)
            collector = DaqCollector([daq])
            with open_master("xcp-test-run", "virtual", CFG, policy=collector) as m:
                m.connect()
                out["before"] = upload_float(m, c.address)
                try:
                    download_float(m, c.address, 0.3)
                except BaseException as err:      # pyxcp ends an unhandled XCP error with SystemExit
                    out["refused"] = str(getattr(err, "error_code", err))
                out["after"] = upload_float(m, c.address)
                collector.setup()
                collector.start()
                time.sleep(1.0)
                collector.stop()
                m.disconnect()
            out["rows"] = collector.snapshot(0)
        except BaseException as err:
            out["error"] = err

    th = threading.Thread(target=job, daemon=True)
    th.start()
    path = tmp_path / "run.json"
    assert cli.main(["run", "--channel", "xcp-test-run", "--interface", "virtual", "--xcp", "--duration", "3",
                     "--status-every", "0", "--json", str(path)]) == 0
    th.join(timeout=10)
    if "error" in out:
        raise out["error"]
    assert "ERR_ACCESS_DENIED" in out["refused"]
    assert out["before"] == out["after"] == pytest.approx(0.15)
    report = json.loads(path.read_text())["xcp"]
    assert report["calibration_changes"] == []
    assert report["calibration_rejected"] and "stale" in report["calibration_rejected"][0]["reason"]
    received, lost = lost_packets([int(v["gateway.cycle_counter"]) for _, v in out["rows"]], modulo=1 << 32)
    print(f"real-time DAQ on a virtual bus: {received} rows in 1 s, lost {lost}")
    assert lost == 0 and received >= 150


def test_a_master_that_connects_while_an_orphaned_daq_list_runs_survives_and_measures(tmp_path):
    """A master that vanished without stopping its DAQ list leaves the gateway sending DAQ to
    nobody (as in the vcan kill-the-master test). The next master's DaqCollector receives those
    packets before setup() has given pyxcp's C++ decoder a layout; pyxcp 0.29 dereferences the
    missing decoder there and the master process dies with SIGSEGV (seen in CI). The collector
    drops and counts them, then measures its own list without a lost row."""
    from rcp_gateway.cli import main as cli
    from rcp_gateway.xcp.registry import Registry
    from rcp_gateway.algorithms import make_controller
    reg = Registry(make_controller("yaw-rate"))
    counter = next(m.address for m in reg.measurements if m.name == "gateway.cycle_counter")
    out = {}

    def daq_list(name):
        return DaqList(name=name, event_num=0, stim=False, enable_timestamps=False,
                       measurements=[("gateway.cycle_counter", counter, 0, "U32")], priority=0, prescaler=1)

    def job():
        try:
            time.sleep(0.8)
            first = DaqCollector([daq_list("gone")])
            with open_master("xcp-test-orphan", "virtual", CFG, policy=first) as m:
                m.connect()
                first.setup()
                first.start()
                time.sleep(0.3)               # leaves without stopping DAQ or disconnecting
            out["first_rows"] = len(first.snapshot(0))
            second = DaqCollector([daq_list("next")])
            with open_master("xcp-test-orphan", "virtual", CFG, policy=second) as m:
                m.connect()
                second.setup()                # the orphaned list's packets arrive meanwhile
                second.start()
                time.sleep(0.8)
                second.stop()
                m.disconnect()
            out["dropped"] = second.daq_before_setup
            out["rows"] = second.snapshot(0)
        except BaseException as err:
            out["error"] = err

    th = threading.Thread(target=job, daemon=True)
    th.start()
    assert cli.main(["run", "--channel", "xcp-test-orphan", "--interface", "virtual", "--xcp", "--duration", "3.5",
                     "--status-every", "0", "--json", str(tmp_path / "run.json")]) == 0
    th.join(timeout=10)
    if "error" in out:
        raise out["error"]
    received, lost = lost_packets([int(v["gateway.cycle_counter"]) for _, v in out["rows"]], modulo=1 << 32)
    print(f"first master {out['first_rows']} rows; second master dropped {out['dropped']} orphaned DAQ packets "
          f"before setup, then {received} rows, lost {lost}")
    assert out["first_rows"] > 0
    assert out["dropped"] > 0                 # the condition that crashed pyxcp did occur
    assert received >= 100 and lost == 0
