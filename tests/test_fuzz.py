"""Fuzzing: random and malformed frames into the codec, through the gateway, and garbage inputs
into the controllers. No exception escapes, no command beyond the limits, no pressure while an
input the controller needs is faulty, and every bad frame is counted under the right reason.

What a frame must decode to is said by an independent oracle (rcp_gateway.wire.fuzz: bit-level
reading of the DBC layout, no cantools decode). The number of examples comes from the hypothesis
profile (tests/conftest.py: "fuzz-quick" by default, HYPOTHESIS_PROFILE=long for a soak); the long run
with a million frames is bench/bench_fuzz.py.
"""
from __future__ import annotations

import itertools
import math
import os
import random
from collections import Counter

import can
import pytest
from hypothesis import given, settings, strategies as st

from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.interface import EscInputs, fields_concerned
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.wire.codec import WHEELS, Codec, ControlMode, FrameError
from rcp_gateway.wire.fuzz import FD_LENGTHS, FrameOracle, Scenario
from rcp_gateway.wire.own_frames import gateway_output_ids

FUZZ = settings(settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "fuzz-quick")))
VEHICLE = ControllerVehicleParams.from_toml()
ORACLE = FrameOracle(Codec())
OWN_IDS = gateway_output_ids()   # the DBC's GW frames (wire.own_frames: the DBC decides)
DEG = math.pi / 180.0
_channels = itertools.count()
# Frames come from random.Random(seed): hypothesis picks (and reports) the seed; its own
# st.randoms() is ~100x slower per draw, too slow for thousands of frames per example.
seeds = st.integers(0, 2**32 - 1)


# -- the oracle itself ------------------------------------------------------------------------
def test_oracle_agrees_with_the_codec_on_valid_frames_of_every_dbc_frame():
    """The oracle's valid payloads decode, and the codec's own encodings are valid to the oracle:
    so a disagreement in the fuzz tests is the codec's, not the oracle's."""
    codec, rng = Codec(), random.Random(1)
    for frame_id in ORACLE.ids:
        for _ in range(50):
            msg = can.Message(arbitration_id=frame_id, is_extended_id=False,
                              data=ORACLE.valid_payload(rng, frame_id))
            assert ORACLE.reason(msg) is None
            codec.decode(msg)
    msg = codec.command_message([409.5, 0.0, 150.0, 0.1], ControlMode.PRESSURE_CONTROL)
    assert ORACLE.reason(msg) is None
    assert ORACLE.reason(can.Message(arbitration_id=0x3A0, is_extended_id=False,
                                     data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0]))) == "reserved_bits"
    assert ORACLE.reason(can.Message(arbitration_id=0x3A0, is_extended_id=False,
                                     data=bytes([0, 0, 0, 0, 0, 0, 0, 0x20]))) == "out_of_range"


# -- decode --------------------------------------------------------------------------------------
def _check_decoded(codec: Codec, frame) -> None:
    for sig, v in frame.values.items():
        lo, hi = codec.signal_range(sig)
        lsb = 1e-6 * max(1.0, abs(hi))
        assert math.isfinite(v) and lo - lsb - abs(hi - lo) * 1e-3 <= v <= hi + lsb + abs(hi - lo) * 1e-3, (sig, v)


@FUZZ
@given(seed=seeds, n=st.integers(1, 300))
def test_decode_of_random_and_mutated_frames(seed, n):
    codec, rng = Codec(), random.Random(seed)
    expected = Counter()
    good = 0
    for _ in range(n):
        msg = ORACLE.any_frame(rng)
        reason = ORACLE.reason(msg)
        try:
            frame = codec.decode(msg)
        except FrameError as err:
            assert reason is not None, f"{msg}: codec rejected a valid frame ({err})"
            assert err.reason == reason, f"{msg}: {err.reason} != oracle {reason} ({err})"
            expected[reason] += 1
            continue
        assert reason is None, f"{msg}: codec accepted a frame the oracle rejects ({reason})"
        _check_decoded(codec, frame)
        good += 1
    assert codec.stats.rejected == expected
    assert codec.stats.rejected_total + sum(codec.stats.decoded.values()) == n
    assert sum(codec.stats.decoded.values()) == good


@pytest.mark.parametrize("frame_id", ORACLE.ids)
def test_every_single_bit_flip_of_every_dbc_frame(frame_id):
    """Exhaustive where random would be luck: each of the 64 bits of a valid frame, flipped."""
    codec, rng = Codec(), random.Random(frame_id)
    for _ in range(3):
        base = ORACLE.valid_payload(rng, frame_id)
        for bit in range(64):
            data = bytearray(base)
            data[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(data))
            reason = ORACLE.reason(msg)
            try:
                codec.decode(msg)
                assert reason is None, (bit, reason)
            except FrameError as err:
                assert err.reason == reason, (bit, err)


@pytest.mark.parametrize("length", [*range(0, 8), *FD_LENGTHS])
def test_fd_and_short_frames_of_a_dbc_id_are_rejected(length):
    codec = Codec()
    fd = length > 8
    msg = can.Message(arbitration_id=0x0D0, is_extended_id=False, is_fd=fd, data=bytes(length))
    with pytest.raises(FrameError) as err:
        codec.decode(msg)
    assert err.value.reason == ("not_classic_can" if fd else "wrong_dlc")


def test_an_8_byte_fd_frame_with_a_valid_payload_is_not_a_sensor_frame():
    """Found writing the fuzz oracle: the codec used to decode a CAN FD frame as the classic sensor frame."""
    codec = Codec()
    good = codec.message("IMU_YawRateAccel", {"yaw_rate": 0.1, "lateral_accel": 1.0,
                                              "longitudinal_accel": 0.0, "imu_counter": 3})
    fd = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, is_fd=True, data=good.data)
    with pytest.raises(FrameError) as err:
        codec.decode(fd)
    assert err.value.reason == "not_classic_can"
    codec.decode(good)


# -- through the gateway --------------------------------------------------------------------------
class Harness:
    """A gateway on a virtual bus, a sender on the same bus, and the checks of every cycle."""

    def __init__(self, algorithm: str, scenario: Scenario):
        channel = f"fuzz-{next(_channels)}-{os.getpid()}"
        self.gw_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.gateway = Gateway(self.gw_bus, Codec(), GatewayConfig(algorithm=algorithm), SimulatedClock(1e-3),
                               vehicle=VEHICLE)
        self.scenario = scenario
        self.expected_rejected = Counter()
        self.own = 0
        self.sent = 0
        self.max_pressure = 0.0
        self.active_cycles = 0
        self.listen = Codec()

    def close(self):
        self.gw_bus.shutdown()
        self.tx.shutdown()

    def send(self, msg: can.Message) -> None:
        if (msg.arbitration_id in OWN_IDS and not msg.is_extended_id
                and not msg.is_error_frame and not msg.is_remote_frame):
            self.own += 1
        else:
            reason = ORACLE.reason(msg)
            if reason is not None:
                self.expected_rejected[reason] += 1
        self.tx.send(msg)
        self.sent += 1

    def cycle(self, k: int, garbage: list[can.Message]) -> None:
        gw = self.gateway
        now = 0.005 * (k + 1)
        for msg in self.scenario.frames(k, now):
            self.send(msg)
        for msg in garbage:
            self.send(msg)
        command = gw.cycle(now)
        _, cmd, _, inputs = gw.history[-1]
        assert cmd is command
        p = command.target_pressure_bar
        assert all(math.isfinite(x) and 0.0 <= x <= VEHICLE.max_pressure_bar for x in p), p
        assert command.control_mode in (ControlMode.PASSIVE, ControlMode.PRESSURE_CONTROL)
        needed = {f for f in inputs.faults if fields_concerned(f) & gw.controller.required_inputs}
        if needed or command.fault:
            assert p == (0.0, 0.0, 0.0, 0.0) and command.control_mode == ControlMode.PASSIVE, (needed, command)
        if any(x > 0 for x in p):
            assert command.control_mode == ControlMode.PRESSURE_CONTROL
            self.active_cycles += 1
        self.max_pressure = max(self.max_pressure, *p)
        # what went on the wire says the same
        sent = {}
        while (msg := self.tx.recv(timeout=0.0)) is not None:
            if msg.arbitration_id in OWN_IDS:
                sent[msg.arbitration_id] = self.listen.decode(msg).values
        tg, status = sent[0x3A0], sent[0x3B0]
        assert tg["control_mode"] in (0, 1)
        assert all(tg[f"target_pressure_{w}_bar"] <= VEHICLE.max_pressure_bar + 0.05 for w in WHEELS)
        assert status["fault_implausible"] == int(any(f.endswith("_implausible") for f in inputs.faults))
        assert status["fault_e2e"] == int(any(f.endswith("_e2e") for f in inputs.faults))

    def check_counts(self) -> None:
        gw = self.gateway
        assert gw.counters.frames_received == self.sent
        assert gw.counters.frames_foreign_command == self.own
        assert gw.counters.frames_rejected == sum(self.expected_rejected.values())
        assert gw.codec.stats.rejected == self.expected_rejected
        assert gw.counters.controller_exceptions == 0


scenarios = st.builds(Scenario, mass=st.just(VEHICLE.mass), speed=st.floats(0.0, 45.0), steering_deg=st.floats(-300.0, 300.0),
                      yaw_rate_dps=st.floats(-80.0, 80.0))


@FUZZ
@given(seed=seeds, algorithm=st.sampled_from(["yaw-rate", "lateral-force", "none"]),
       scenario=scenarios, cycles=st.integers(10, 80), garbage_rate=st.sampled_from([0.0, 0.5, 2.0, 6.0]))
def test_gateway_cycles_with_garbage_on_the_bus(seed, algorithm, scenario, cycles, garbage_rate):
    h, rng = Harness(algorithm, scenario), random.Random(seed)
    try:
        for k in range(cycles):
            n = min(20, int(rng.expovariate(1.0 / garbage_rate))) if garbage_rate else 0
            h.cycle(k, [ORACLE.any_frame(rng) for _ in range(n)])
        h.check_counts()
    finally:
        h.close()


def test_the_scenario_makes_the_escs_brake_so_the_limits_are_really_tested():
    """Oversteer at 25 m/s (yaw rate far above the reference): without garbage both ESCs build
    pressure; with garbage it stays within the limits (the fuzz test's checks)."""
    for algorithm in ("yaw-rate", "lateral-force"):
        h = Harness(algorithm, Scenario(speed=25.0, steering_deg=20.0, yaw_rate_dps=40.0))
        rng = random.Random(5)
        try:
            for k in range(200):
                h.cycle(k, [ORACLE.any_frame(rng) for _ in range(3)] if k >= 100 else [])
            h.check_counts()
        finally:
            h.close()
        assert h.active_cycles > 20 and 5.0 < h.max_pressure <= VEHICLE.max_pressure_bar, (algorithm, h.max_pressure)


def test_error_and_remote_frames_with_our_ids_are_rejected_not_taken_for_another_sender():
    """Found writing the fuzz oracle: a remote or error frame with ID 0x3A0 was counted as 'another node
    sends our command frame' instead of a rejected frame."""
    h = Harness("yaw-rate", Scenario(speed=20.0, steering_deg=0.0, yaw_rate_dps=0.0))
    try:
        h.cycle(0, [can.Message(arbitration_id=0x3A0, is_extended_id=False, is_remote_frame=True, dlc=8),
                    can.Message(arbitration_id=0x3B0, is_extended_id=False, is_error_frame=True, data=bytes(8)),
                    Codec().command_message([10.0] * 4, ControlMode.PRESSURE_CONTROL)])
        h.check_counts()
        assert h.gateway.counters.frames_foreign_command == 1
        assert h.gateway.codec.stats.rejected == Counter({"not_a_data_frame": 2})
    finally:
        h.close()


# -- the controllers ------------------------------------------------------------------------------
_bad = st.sampled_from([math.nan, math.inf, -math.inf, 1e9, -1e9, 1e308, -0.0, 5e-324])


def _scalar(lo, hi):
    return st.one_of(st.floats(lo, hi), st.floats(lo, hi), _bad, st.floats(allow_nan=True, allow_infinity=True))


def _quad(lo, hi):
    return st.tuples(*[_scalar(lo, hi)] * 4)


_FAULT_NAMES = ["steering_stale", "yaw_rate_stale", "wheel_speed_stale", "hub_force_stale", "pressure_stale",
                "invalid_input", "bus_error", "yaw_rate_implausible", "wheel_speed_implausible",
                "steering_wheel_angle_implausible", "fault_yaw_rate_stale", "lateral_force_invalid", "overrun",
                "something_unknown"]

esc_inputs = st.builds(
    EscInputs,
    steering_wheel_angle=_scalar(-16.0, 16.0), yaw_rate=_scalar(-5.5, 5.5),
    lateral_accel=_scalar(-25.0, 25.0), longitudinal_accel=_scalar(-25.0, 25.0),
    wheel_speed=_quad(-1.0, 110.0),
    lateral_force=st.one_of(st.none(), _quad(-16000.0, 16000.0)),
    longitudinal_force=st.one_of(st.none(), _quad(-16000.0, 16000.0)),
    normal_force=st.one_of(st.none(), _quad(-2000.0, 21000.0)),
    wheel_pressure_bar=st.one_of(st.none(), _quad(-10.0, 310.0)),
    steering_wheel_rate=st.one_of(st.none(), _scalar(-40.0, 40.0)),
    faults=st.frozensets(st.sampled_from(_FAULT_NAMES), max_size=3),
)

# a sane oversteer input, so that sequences also contain cycles in which the controller brakes
_OVER = EscInputs(steering_wheel_angle=20 * DEG, yaw_rate=40 * DEG, lateral_accel=8.0, longitudinal_accel=0.0,
                  wheel_speed=(25.0,) * 4, lateral_force=(2000.0,) * 4, longitudinal_force=(0.0,) * 4,
                  normal_force=(4400.0,) * 4, wheel_pressure_bar=(0.0,) * 4)


@FUZZ
@given(name=st.sampled_from(["yaw-rate", "lateral-force", "none"]),
       steps=st.lists(st.tuples(st.one_of(st.just(_OVER), esc_inputs),
                                st.one_of(st.just(0.005), st.floats(allow_nan=True, allow_infinity=True))),
                      min_size=1, max_size=60))
def test_controllers_on_garbage_inputs(name, steps):
    ctrl = make_controller(name, VEHICLE)
    for inputs, dt in steps:
        cmd = ctrl.step(inputs, dt)
        p = cmd.target_pressure_bar
        assert len(p) == 4 and all(math.isfinite(x) and 0.0 <= x <= VEHICLE.max_pressure_bar for x in p), p
        assert cmd.control_mode in (ControlMode.PASSIVE, ControlMode.PRESSURE_CONTROL)
        assert math.isfinite(cmd.yaw_moment_demand)
        needed = {f for f in inputs.faults if fields_concerned(f) & ctrl.required_inputs}
        if needed or cmd.fault:
            assert p == (0.0, 0.0, 0.0, 0.0) and cmd.control_mode == ControlMode.PASSIVE, (needed, cmd)
            assert cmd.fault is not None or not ctrl.required_inputs
        if any(x > 0 for x in p):
            assert cmd.control_mode == ControlMode.PRESSURE_CONTROL
