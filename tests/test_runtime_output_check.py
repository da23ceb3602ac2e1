"""A controller's command the gateway's frames cannot carry is invalid (the safe state,
controller_output_invalid), never an exception out of the cycle: was, a list of three target
pressures raised ValueError in the 0x3A0 encoder, a yaw moment of None TypeError in the status
frame's clamp, NaN a FrameError in its encoder."""
from __future__ import annotations

import math
from dataclasses import replace

import can
import pytest

from rcp_gateway.algorithms.interface import passive_command
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.wire.codec import Codec, ControlMode
from rcp_gateway.wire.own_frames import frames_sent_in


class _Fixed:
    required_inputs = frozenset()

    def __init__(self, like, **fields):
        self.name, self.algorithm, self.fields = like.name, like.algorithm, fields

    def step(self, inputs, dt):
        return replace(passive_command(), control_mode=ControlMode.PRESSURE_CONTROL, **self.fields)


@pytest.mark.parametrize("fields", [
    {"target_pressure_bar": [1.0, 2.0, 3.0]},
    {"target_pressure_bar": (1.0, 2.0, 3.0, 4.0, 5.0)},
    {"target_pressure_bar": (1.0, None, 0.0, 0.0)},
    {"target_pressure_bar": [1.0, "2", 0.0, 0.0]},
    {"target_pressure_bar": 7.0},
    {"motor_torque": [0.0, 0.0, 0.0]},
    {"yaw_moment_demand": None},
    {"yaw_moment_demand": math.nan},
    {"yaw_moment_demand": "12"},
])
def test_what_the_frames_cannot_carry_is_invalid_not_an_exception(fields):
    bus = can.Bus(interface="virtual", channel=f"output-check-{id(fields)}")
    try:
        gw = Gateway(bus, Codec(), GatewayConfig(algorithm="yaw-rate", timeout_factor=100.0), SimulatedClock())
        gw.controller = _Fixed(gw.controller, **fields)
        gw.snapshot.timeouts = {f: math.inf for f in gw.snapshot.timeouts}     # no input stale: the output judged
        gw.snapshot._timeout_list = tuple(gw.snapshot.timeouts.items())
        for k in range(3):
            cmd = gw.cycle(0.005 * k)
        assert cmd.fault == "controller_output_invalid" and cmd.control_mode == ControlMode.PASSIVE
        assert gw.counters.frames_sent == sum(frames_sent_in(3, 200.0).values()) and gw.counters.send_errors == 0
    finally:
        bus.shutdown()


@pytest.mark.parametrize("fields", [
    {"target_pressure_bar": [1.0, 2.0, 3.0, 0.0]},     # a list of four: still a command
    {"yaw_moment_demand": math.inf},                   # clamped to the frame's range
    {"yaw_moment_demand": 3},
])
def test_a_command_the_frames_carry_is_sent(fields):
    bus = can.Bus(interface="virtual", channel=f"output-ok-{id(fields)}")
    try:
        gw = Gateway(bus, Codec(), GatewayConfig(algorithm="yaw-rate"), SimulatedClock())
        gw.controller = _Fixed(gw.controller, **fields)
        gw.snapshot.timeouts = {f: math.inf for f in gw.snapshot.timeouts}
        gw.snapshot._timeout_list = tuple(gw.snapshot.timeouts.items())
        cmd = gw.cycle(0.0)
        assert cmd.fault is None and cmd.control_mode == ControlMode.PRESSURE_CONTROL
        assert gw.counters.frames_sent == sum(frames_sent_in(1, 200.0).values())    # the DBC's gateway frames
    finally:
        bus.shutdown()
