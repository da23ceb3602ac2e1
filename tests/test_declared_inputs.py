"""An algorithm reads what it declares and nothing else, proven in the closed loop: frames
that carry none of its declared inputs can stop from the first cycle on, and its 0x3A0
commands stay bit-identical (lockstep, real frames on the virtual bus)."""
from __future__ import annotations

import pytest

from plugin_template import entry_points, write_template
from rcp_gateway.algorithms import ALGORITHMS, make_controller
from rcp_gateway.algorithms.interface import declared_inputs
from rcp_gateway.inputs.sources import input_frames
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import COMMAND_FRAME, INPUT_FRAMES, Codec

CODEC = Codec()
FILLS = input_frames(CODEC)          # EscInputs field -> the frames that fill it


def input_fields_of(frame: str) -> set[str]:
    return {field for field, frames in FILLS.items() if frame in frames}
COMMAND_ID = CODEC.frame_id(COMMAND_FRAME)
HUB_IDS = (0x100, 0x101, 0x102)
SWD = {"amplitude_deg": 270.0}


def _commands(algorithm: str, stopped_ids=()) -> list[tuple[float, bytes]]:
    """Every 0x3A0 on the bus: (timestamp, payload)."""
    seen = []

    def listen(msg):
        if msg.arbitration_id == COMMAND_ID:
            seen.append((round(msg.timestamp, 9), bytes(msg.data)))

    faults = (f"stop:{','.join(hex(i) for i in stopped_ids)}",) if stopped_ids else ()
    simulate("sine-with-dwell", algorithm, maneuver_params=SWD, bus_listeners=(listen,), faults=faults)
    return seen


def _undeclared_frame_ids(algorithm: str) -> tuple[int, ...]:
    declared = declared_inputs(make_controller(algorithm))
    return tuple(sorted(CODEC.frame_id(f) for f in INPUT_FRAMES if not input_fields_of(f) & declared))


def test_hub_frames_are_what_the_fault_spec_stops():
    names = {CODEC.frame_name(i) for i in HUB_IDS}
    assert names == {"HUB_LateralForce", "HUB_LongitudinalForce", "HUB_VerticalForce"}
    assert set().union(*(input_fields_of(n) for n in names)) == {
        "lateral_force", "longitudinal_force", "normal_force"}


def test_yaw_rate_esc_commands_bit_identical_without_hub_frames():
    """The production ESC has no hub bearings: stopping 0x100-0x102 changes nothing it sends."""
    clean = _commands("yaw-rate")
    stopped = _commands("yaw-rate", HUB_IDS)
    assert any(data != bytes(8) for _, data in clean)        # it did intervene
    assert stopped == clean


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_frames_outside_the_declared_inputs_do_not_matter(algorithm):
    undeclared = _undeclared_frame_ids(algorithm)
    if algorithm == "yaw-rate":
        assert set(HUB_IDS) <= set(undeclared)
    if algorithm == "lateral-force":                      # it reads no gyro/accelerometer
        assert CODEC.frame_id("IMU_YawRateAccel") in undeclared
    assert undeclared, f"{algorithm} declares every input frame: nothing to stop"
    assert _commands(algorithm, undeclared) == _commands(algorithm)


def test_stopping_a_declared_frame_does_change_the_commands():
    """The test above could pass on a test that stops nothing: this one must differ."""
    assert _commands("lateral-force", HUB_IDS) != _commands("lateral-force")


# -- plugins: the same rule, the same proof (docs/own-algorithm.md) ---------------------------
# module:Class names of plugin algorithms held to it; the template's class comes from the doc
PLUGIN_ALGORITHMS = tuple(entry_points().values())      # ("my_esc:OuterFrontEsc",)


@pytest.fixture
def template_on_path(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(write_template(tmp_path)))


@pytest.mark.parametrize("algorithm", PLUGIN_ALGORITHMS)
def test_a_plugins_undeclared_frames_do_not_matter_and_a_declared_one_does(template_on_path, algorithm):
    undeclared = _undeclared_frame_ids(algorithm)
    assert undeclared, f"{algorithm} declares every input frame: nothing to stop"
    clean = _commands(algorithm)
    assert any(data != bytes(8) for _, data in clean)        # it did brake
    assert _commands(algorithm, undeclared) == clean
    declared = [i for i in (CODEC.frame_id(f) for f in INPUT_FRAMES) if i not in undeclared]
    assert _commands(algorithm, declared[:1]) != clean     # the test can fail
