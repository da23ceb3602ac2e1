"""XCP inside the gateway loop: fuzzed XCP traffic beside the sensor frames leaves the loop
as it was (same commands, same counters) unless a valid calibration was applied, bounded
XCP work per cycle, and a master that disappears mid-DAQ."""
from __future__ import annotations

import itertools
import math
import os
import random
import struct

import can
from hypothesis import given, settings, strategies as st

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.fuzz import Scenario
from rcp_gateway.xcp import Registry, XcpConfig, XcpService
from rcp_gateway.xcp import protocol as P
from rcp_gateway.xcp.registry import CAL_BASE, MEAS_BASE

FUZZ = settings(settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "fuzz-quick")))
VEHICLE = ControllerVehicleParams.from_toml()
OVERSTEER = Scenario(mass=VEHICLE.mass, speed=25.0, steering_deg=20.0, yaw_rate_dps=40.0)
CFG = XcpConfig()
_channels = itertools.count()


class Pair:
    """Two gateways on two buses fed the same sensor frames; the first serves XCP."""

    def __init__(self, algorithm, config=CFG):
        self.buses = []
        self.gws, self.tx = [], []
        for with_xcp in (True, False):
            ch = f"xcpgw-{next(_channels)}-{os.getpid()}"
            gw_bus = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
            tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
            self.buses += [gw_bus, tx]
            gw = Gateway(gw_bus, Codec(), GatewayConfig(algorithm=algorithm), SimulatedClock(1e-3), vehicle=VEHICLE)
            if with_xcp:
                gw.xcp = XcpService(Registry(gw.controller, vehicle=VEHICLE), config)
            self.gws.append(gw)
            self.tx.append(tx)
        self.xcp_out: list[list[bytes]] = []

    def cycle(self, k, xcp_packets=(), both=False):
        """both: the clean gateway gets the same frames (to it: foreign frames of an unknown ID)."""
        now = 0.005 * (k + 1)
        for tx in self.tx:
            for msg in OVERSTEER.frames(k, now):
                tx.send(msg)
        for pkt in xcp_packets:
            for tx in (self.tx if both else self.tx[:1]):
                tx.send(can.Message(arbitration_id=CFG.cmd_id, is_extended_id=False, data=pkt))
        cmds = [gw.cycle(now) for gw in self.gws]
        out = []
        while (msg := self.tx[0].recv(timeout=0.0)) is not None:
            if msg.arbitration_id == CFG.res_id:
                out.append(bytes(msg.data))
        while self.tx[1].recv(timeout=0.0) is not None:
            pass
        self.xcp_out.append(out)
        return cmds

    def close(self):
        for b in self.buses:
            b.shutdown()


def _cto(cmd, *parts):
    return bytes((cmd,)) + b"".join(parts)


_packet = st.one_of(
    st.binary(min_size=0, max_size=8),
    st.sampled_from([b"\xff\x00", b"\xfd", b"\xfa\x00", b"\xd6", b"\xdd\x01", b"\xdd\x00", b"\xfe",
                     _cto(P.ALLOC_DAQ, b"\x00", struct.pack("<H", 1)), _cto(P.ALLOC_ODT, b"\x00", struct.pack("<HB", 0, 2)),
                     _cto(P.ALLOC_ODT_ENTRY, b"\x00", struct.pack("<HBB", 0, 0, 1)),
                     _cto(P.SET_DAQ_PTR, b"\x00", struct.pack("<HBB", 0, 0, 0)),
                     _cto(P.WRITE_DAQ, b"\xff\x04\x00", struct.pack("<I", MEAS_BASE)),
                     _cto(P.SET_DAQ_LIST_MODE, b"\x00", struct.pack("<HHBB", 0, 0, 1, 0)),
                     _cto(P.START_STOP_DAQ_LIST, b"\x01", struct.pack("<H", 0))]),
    st.integers(0, 60).map(lambda i: _cto(P.SET_MTA, b"\x00\x00\x00", struct.pack("<I", CAL_BASE + 4 * i))),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(lambda x: _cto(P.DOWNLOAD, b"\x04", struct.pack("<f", x))),
)


@FUZZ
@given(algorithm=st.sampled_from(["yaw-rate", "lateral-force"]), seed=st.integers(0, 2**32 - 1),
       schedule=st.lists(st.lists(_packet, max_size=12), min_size=20, max_size=60))
def test_fuzzed_xcp_traffic_leaves_the_loop_as_it_was(algorithm, seed, schedule):
    pair = Pair(algorithm)
    xgw, clean = pair.gws
    try:
        first_change = None
        for k, packets in enumerate(schedule):
            a, b = pair.cycle(k, packets)
            reg = xgw.xcp.registry
            if first_change is None and reg.changes:
                first_change = k
            if first_change is None:
                assert a == b, f"cycle {k}: XCP traffic without a calibration changed the command"
            assert all(math.isfinite(p) and 0.0 <= p <= VEHICLE.max_pressure_bar for p in a.target_pressure_bar)
            # bounded work: a few answers and at most max_odt DAQ frames per cycle
            assert len(pair.xcp_out[-1]) <= CFG.max_commands_per_cycle + CFG.max_odt
        for name in ("frames_received", "frames_rejected", "controller_exceptions", "frames_foreign_command"):
            assert getattr(xgw.counters, name) == getattr(clean.counters, name), name
        assert xgw.counters.controller_exceptions == 0
        for e in xgw.xcp.registry.changes:
            c = xgw.xcp.registry.by_name[e["name"]]
            assert e["new"] is None or c.lower <= e["new"] <= c.upper
    finally:
        pair.close()


def _start_daq(pair, k0):
    """CONNECT and a 2-ODT DAQ list on the cycle event, one command per cycle as a master sends them."""
    reg = pair.gws[0].xcp.registry
    counter = next(m.address for m in reg.measurements if m.name == "gateway.cycle_counter")
    seq = [b"\xff\x00", b"\xd6", _cto(P.ALLOC_DAQ, b"\x00", struct.pack("<H", 1)),
           _cto(P.ALLOC_ODT, b"\x00", struct.pack("<HB", 0, 2)),
           _cto(P.ALLOC_ODT_ENTRY, b"\x00", struct.pack("<HBB", 0, 0, 1)),
           _cto(P.ALLOC_ODT_ENTRY, b"\x00", struct.pack("<HBB", 0, 1, 1)),
           _cto(P.SET_DAQ_PTR, b"\x00", struct.pack("<HBB", 0, 0, 0)),
           _cto(P.WRITE_DAQ, b"\xff\x04\x00", struct.pack("<I", counter)),
           _cto(P.SET_DAQ_PTR, b"\x00", struct.pack("<HBB", 0, 1, 0)),
           _cto(P.WRITE_DAQ, b"\xff\x04\x00", struct.pack("<I", counter + 4)),
           _cto(P.SET_DAQ_LIST_MODE, b"\x00", struct.pack("<HHBB", 0, 0, 1, 0)),
           _cto(P.START_STOP_DAQ_LIST, b"\x02", struct.pack("<H", 0)), b"\xdd\x01"]
    for i, pkt in enumerate(seq):
        a, b = pair.cycle(k0 + i, [pkt])
        assert a == b
        assert pair.xcp_out[-1][0][0] == P.PID_RES, (pkt.hex(), pair.xcp_out[-1])
    return k0 + len(seq)


def test_a_master_that_disappears_mid_daq_changes_nothing_and_daq_stays_bounded():
    pair = Pair("yaw-rate")
    try:
        k = _start_daq(pair, 0)
        for k in range(k, k + 200):                  # the master is gone: no command any more
            a, b = pair.cycle(k)
            assert a == b
            assert len(pair.xcp_out[-1]) == 2         # the two ODTs, every cycle, nothing more
        counters = [struct.unpack_from("<I", out[0], 1)[0] for out in pair.xcp_out[-200:]]
        assert counters == list(range(counters[0], counters[0] + 200))
        a, b = pair.cycle(k + 1, [b"\xff\x00"])       # a new master connects: the session answers
        assert pair.xcp_out[-1][0][0] == P.PID_RES
    finally:
        pair.close()


def test_idle_timeout_drops_the_session_and_stops_daq():
    pair = Pair("yaw-rate", XcpConfig(idle_timeout_s=0.1))
    try:
        k = _start_daq(pair, 0)
        for k in range(k, k + 40):
            pair.cycle(k)
        assert [len(o) for o in pair.xcp_out[-15:]] == [0] * 15  # 0.1 s = 20 cycles after the last command
        assert pair.gws[0].xcp.counters.sessions_dropped_idle == 1
        assert not pair.gws[0].xcp.slave.connected
    finally:
        pair.close()


def test_a_flood_of_xcp_frames_is_bounded_per_cycle():
    pair = Pair("yaw-rate")
    rng = random.Random(3)
    try:
        for k in range(30):
            packets = [b"\xff\x00"] + [bytes(rng.randrange(256) for _ in range(rng.randrange(9))) for _ in range(100)]
            a, b = pair.cycle(k, packets, both=True)
            # a flood beyond the gateway's drain bound is a bus flood, XCP or not: the same
            # command as the gateway without XCP given the same frames (safe state when it overflows)
            assert a == b
            assert len(pair.xcp_out[-1]) <= CFG.max_commands_per_cycle
        svc = pair.gws[0].xcp
        assert svc.counters.frames_dropped_queue > 0 and len(svc._queue) <= CFG.queue_limit
    finally:
        pair.close()


def test_run_caps_daq_frames_per_cycle_by_the_bus_budget_and_says_when_told_more():
    """`run --xcp` at 200 Hz: 4 DAQ frames per cycle would put the bus at 66 % worst case (DBC
    frames + one command/response per cycle), over the 60 % ceiling; the default cap is what fits."""
    import argparse

    from rcp_gateway.cli.xcp import add_run_args, budget_max_odt, config_from_args
    from rcp_gateway.wire.budget import LOAD_LIMIT, bus_budget
    from rcp_gateway.wire.codec import Codec
    from rcp_gateway.cli.xcp import budget_rows

    def load(n, rate):
        return sum(r.bits_per_s for r in bus_budget(Codec(), motors=False) + budget_rows(n, rate)) / 500_000

    for rate in (100.0, 200.0, 500.0):
        n = budget_max_odt(rate)
        assert n == 0 or load(n, rate) <= LOAD_LIMIT
        assert n == 4 or load(n + 1, rate) > LOAD_LIMIT
    p = argparse.ArgumentParser()
    p.add_argument("--rate-hz", type=float, default=200.0)
    add_run_args(p)
    lines = []
    assert config_from_args(p.parse_args(["--xcp"]), warn=lines.append).max_odt == 2 and lines == []
    assert config_from_args(p.parse_args(["--xcp", "--xcp-max-odt", "4"]), warn=lines.append).max_odt == 4
    from rcp_gateway.cli.xcp import xcp_bus_load       # 67.5 % with GW_Reference 0x3B1 (66.1 before)
    assert len(lines) == 1 and f"{100 * xcp_bus_load(4, 200.0):.1f} %" in lines[0] and "2 would keep it" in lines[0]
    assert config_from_args(p.parse_args(["--xcp", "--rate-hz", "1000"]), warn=lines.append).max_odt == 1
    assert len(lines) == 2 and "over its 60 % budget" in lines[1]


def test_the_daq_cap_counts_the_motor_frames_on_a_car_with_machines():
    """A car with [motors]: the gateway sends 0x3A1 every cycle and the plant 0x120, so at 200 Hz
    the bus has room for one DAQ frame per cycle, not two (59.4 % vs 64.8 % worst case with 2,
    GW_Reference 0x3B1 included; 58.1 / 63.4 % before it)."""
    import argparse

    from rcp_gateway.cli.xcp import add_run_args, budget_max_odt, config_from_args, xcp_bus_load
    from rcp_gateway.wire.budget import LOAD_LIMIT
    from sim_plant.params import load_vehicle
    assert budget_max_odt(200.0) == 2 and budget_max_odt(200.0, motors=True) == 1
    assert xcp_bus_load(1, 200.0, motors=True) <= LOAD_LIMIT < xcp_bus_load(2, 200.0, motors=True)
    assert xcp_bus_load(1, 200.0, motors=True) > xcp_bus_load(1, 200.0)
    p = argparse.ArgumentParser()
    p.add_argument("--rate-hz", type=float, default=200.0)
    p.add_argument("--vehicle-file")
    add_run_args(p)
    motor_file = load_vehicle("suv-in-wheel-motors").source
    assert config_from_args(p.parse_args(["--xcp", "--vehicle-file", str(motor_file)])).max_odt == 1
    assert config_from_args(p.parse_args(["--xcp", "--vehicle-file", str(load_vehicle("suv-thesis").source)])).max_odt == 2
