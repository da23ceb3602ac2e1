"""The codec: round trips in SI units, the documented byte layouts, every rejection path.

Expected bytes of the documented frames (0x3A0, 0x2A1) are built by hand from the
tables in docs/reference.md section 1, never through cantools, so a DBC or codec
mistake cannot hide behind the library that made it.
"""
from __future__ import annotations

import math
from pathlib import Path

import can
import pytest
from hypothesis import given, settings, strategies as st

from rcp_gateway.wire.fuzz import FrameOracle, e2e_crc8
from rcp_gateway.wire.codec import (COMMAND_FRAME, STATUS_FRAME, WHEEL_SPEED_FRAME, WHEELS, Codec,
                                    ControlMode, FrameError, iter_decoded)

KMH = 1.0 / 3.6          # km/h -> m/s
DEG = math.pi / 180.0    # deg -> rad


@pytest.fixture
def codec() -> Codec:
    return Codec()


def _lsb_si(codec: Codec, frame: str, signal: str) -> float:
    """One bit of a signal in the code's units (0 for integer-valued signals)."""
    spec = codec._spec_by_name(frame)
    s = next(s for s in spec.signals if s.name == signal)
    if s.to_si is None:
        return 0.0
    return abs(spec.message.get_signal_by_name(s.dbc_name).scale) * s.to_si


def _is_int_signal(codec: Codec, frame: str, signal: str) -> bool:
    return _lsb_si(codec, frame, signal) == 0.0


def _values_at(codec: Codec, frame: str, where: str) -> dict[str, float]:
    """All signals of a frame at 'min', 'max' or 'mid' of their physical range."""
    out = {}
    for sig in codec.signal_names(frame):
        lo, hi = codec.signal_range(sig)
        v = {"min": lo, "max": hi, "mid": (lo + hi) / 2}[where]
        out[sig] = int(round(v)) if _is_int_signal(codec, frame, sig) else v
    return out


def _assert_round_trip(codec: Codec, frame: str, values: dict[str, float]):
    data = codec.encode(frame, values)
    decoded = codec.decode_raw(codec.frame_id(frame), data)
    assert decoded.name == frame
    assert set(decoded.values) == set(values)
    for sig, v in values.items():
        tol = _lsb_si(codec, frame, sig) / 2
        if tol == 0.0:
            assert decoded.values[sig] == v and isinstance(decoded.values[sig], int), sig
        else:
            assert decoded.values[sig] == pytest.approx(v, abs=tol * 1.0001), sig


# Parametrisation comes from the checkout's DBC (explicit path), so collection never
# depends on the package data; the tests themselves use `codec`, the default Codec() (the
# installed package's DBC in CI), and fail one by one if it cannot find its DBC.
_CHECKOUT = Codec(Path(__file__).resolve().parents[1] / "dbc" / "rcp_gateway.dbc")
ALL_FRAMES = _CHECKOUT.frame_names


# -- round trips ------------------------------------------------------------------------
@pytest.mark.parametrize("frame", ALL_FRAMES)
@pytest.mark.parametrize("where", ["min", "max", "mid"])
def test_round_trip_every_frame(codec, frame, where):
    _assert_round_trip(codec, frame, _values_at(codec, frame, where))


def _signed(codec: Codec, frame: str) -> list[str]:
    return [s for s in codec.signal_names(frame) if codec.signal_range(s)[0] < 0]


SIGNED_FRAMES = [f for f in ALL_FRAMES if _signed(_CHECKOUT, f)]


def test_signed_frames_are_the_expected_ones():
    assert set(SIGNED_FRAMES) == {"SAS_Steering", "IMU_YawRateAccel", "INS_Reference",
                                  "HUB_LateralForce", "HUB_LongitudinalForce", "GW_Status",
                                  "MCU_MotorTorque", "GW_MotorTorque", "GW_Reference"}


@pytest.mark.parametrize("frame", SIGNED_FRAMES)
def test_round_trip_negative_values_of_signed_signals(codec, frame):
    values = _values_at(codec, frame, "mid")
    for sig in _signed(codec, frame):       # about a quarter of the negative range, off-grid
        values[sig] = codec.signal_range(sig)[0] * 0.2537
    _assert_round_trip(codec, frame, values)


@settings(max_examples=60, deadline=None, database=None)  # no .hypothesis/ in the checkout
@given(data=st.data())
def test_round_trip_random_values(data):
    codec = Codec()
    frame = data.draw(st.sampled_from(ALL_FRAMES))
    values = {}
    for sig in codec.signal_names(frame):
        lo, hi = codec.signal_range(sig)
        if _is_int_signal(codec, frame, sig):
            values[sig] = data.draw(st.integers(int(lo), int(hi)))
        else:
            values[sig] = data.draw(st.floats(lo, hi, allow_nan=False))
    _assert_round_trip(codec, frame, values)


def _protect(frame_id: int, data: bytes) -> bytes:
    """The payload with the E2E CRC a protected frame must carry (the fuzz oracle's bitwise CRC)."""
    return FrameOracle(Codec()).with_crc(frame_id, data)


def test_decode_converts_to_si_units(codec):
    # SAS_Steering by hand: angle 90.0 deg = raw 900 = 0x0384, rate -10 deg/s = raw -20,
    # counter 7, CRC-8/SAE-J1850 over C0 00 + bytes 0-6 in byte 7.
    body = bytes([0x84, 0x03]) + (-20).to_bytes(2, "little", signed=True) + bytes([0x07, 0, 0])
    data = body + bytes([e2e_crc8(bytes([0xC0, 0x00]) + body)])
    f = codec.decode_raw(0xC0, data)
    assert f.values["steering_wheel_angle"] == pytest.approx(math.pi / 2)
    assert f.values["steering_wheel_rate"] == pytest.approx(-10 * DEG)
    assert f.values["sas_counter"] == 7


def test_encode_accepts_values_within_half_a_bit_of_the_limit(codec):
    # 409.54 bar rounds onto raw 4095 = 409.5 bar: accepted, saturated at the limit.
    data = codec.command_message([409.54, 0, 0, 0], ControlMode.PASSIVE).data
    assert data[0] == 0xFF and data[1] == 0x0F
    with pytest.raises(FrameError):
        codec.command_message([409.56, 0, 0, 0], ControlMode.PASSIVE)


def test_stats_count_encoded_and_decoded(codec):
    msg = codec.command_message([1, 2, 3, 4], ControlMode.PRESSURE_CONTROL)
    codec.decode(msg)
    codec.decode(msg)
    assert codec.stats.encoded[COMMAND_FRAME] == 1
    assert codec.stats.decoded[COMMAND_FRAME] == 2
    assert codec.stats.rejected_total == 0


# -- documented byte layouts (reference.md section 1, by hand) -------------------------
def tgprs_bytes(raw: tuple[int, int, int, int], mode: int) -> bytes:
    """0x3A0 from the documented table: 12-bit pressures at bits 0/16/32/48, low byte
    first; byte 7 = Control Mode (bits 60-63) | RR_TgPrs high nibble (bits 56-59)."""
    fl, fr, rl, rr = raw
    return bytes([fl & 0xFF, fl >> 8,
                  fr & 0xFF, fr >> 8,
                  rl & 0xFF, rl >> 8,
                  rr & 0xFF, (mode << 4) | (rr >> 8)])


def whl_spd_bytes(raw: tuple[int, int, int, int]) -> bytes:
    """0x2A1 from the documented table: four 16-bit wheel speeds, low byte first."""
    out = b""
    for r in raw:
        out += bytes([r & 0xFF, r >> 8])
    return out


@pytest.mark.parametrize("bar, mode", [
    ((123.4, 409.5, 0.1, 250.0), 1),
    ((0.0, 0.0, 0.0, 409.5), 0),     # RR high nibble all ones next to mode 0
    ((409.5, 0.0, 409.5, 0.0), 1),
    ((12.3, 45.6, 78.9, 101.1), 0),
])
def test_tgprs_0x3a0_layout_byte_by_byte(codec, bar, mode):
    raw = tuple(round(p / 0.1) for p in bar)       # 0.1 bar per bit
    expected = tgprs_bytes(raw, mode)
    msg = codec.command_message(bar, mode)
    assert msg.arbitration_id == 0x3A0 and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data) == expected, f"{bytes(msg.data).hex(' ')} != {expected.hex(' ')}"
    # And the other way: the hand-built bytes decode to the same values.
    f = codec.decode_raw(0x3A0, expected)
    for w, p in zip(WHEELS, bar):
        assert f.values[f"target_pressure_{w}_bar"] == pytest.approx(p, abs=0.05)
    assert f.values["control_mode"] == mode


def test_tgprs_0x3a0_pinned_literal(codec):
    # FL 123.4 bar = 1234 = 0x4D2, FR 409.5 = 0xFFF, RL 0.1 = 0x001, RR 250.0 = 2500 = 0x9C4,
    # mode 1: byte 7 = 0x1 << 4 | 0x9 = 0x19.
    msg = codec.command_message([123.4, 409.5, 0.1, 250.0], ControlMode.PRESSURE_CONTROL)
    assert bytes(msg.data) == bytes.fromhex("D2 04 FF 0F 01 00 C4 19")


@pytest.mark.parametrize("wheel", range(4))
def test_tgprs_each_pressure_lands_in_its_own_bytes(codec, wheel):
    bar = [0.0] * 4
    bar[wheel] = 409.5
    data = bytes(codec.command_message(bar, ControlMode.PASSIVE).data)
    expected = bytearray(8)
    expected[2 * wheel], expected[2 * wheel + 1] = 0xFF, 0x0F
    assert data == bytes(expected)


def test_tgprs_control_mode_in_high_nibble_of_byte_7(codec):
    data = bytes(codec.command_message([0, 0, 0, 0], ControlMode.PRESSURE_CONTROL).data)
    assert data == bytes([0, 0, 0, 0, 0, 0, 0, 0x10])


@pytest.mark.parametrize("kmh", [
    (100.0, 0.03125, 2047.96875, 50.5),
    (0.0, 0.0, 0.0, 0.0),
    (36.0, 36.03125, 72.0, 1024.0),
])
def test_whl_spd_0x2a1_layout_byte_by_byte(codec, kmh):
    raw = tuple(round(v * 32) for v in kmh)        # 1/32 km/h per bit
    expected = whl_spd_bytes(raw)
    values = {f"wheel_speed_{w}": v * KMH for w, v in zip(WHEELS, kmh)}   # code speaks m/s
    data = codec.encode(WHEEL_SPEED_FRAME, values)
    assert codec.frame_id(WHEEL_SPEED_FRAME) == 0x2A1
    assert data == expected, f"{data.hex(' ')} != {expected.hex(' ')}"
    f = codec.decode_raw(0x2A1, expected)
    for w, v in zip(WHEELS, kmh):
        assert f.values[f"wheel_speed_{w}"] == pytest.approx(v * KMH, abs=1e-9)


def test_whl_spd_0x2a1_pinned_literal(codec):
    # FL 100 km/h = 3200 = 0x0C80, FR 1 bit, RL all ones, RR 50.5 km/h = 1616 = 0x0650.
    values = {"wheel_speed_fl": 100 * KMH, "wheel_speed_fr": 0.03125 * KMH,
              "wheel_speed_rl": 2047.96875 * KMH, "wheel_speed_rr": 50.5 * KMH}
    assert codec.encode(WHEEL_SPEED_FRAME, values) == bytes.fromhex("80 0C 01 00 FF FF 50 06")


# -- rejections: every path checks err.reason and the counter ---------------------------
def _expect_reject(codec: Codec, reason: str, fn, *args, **kw) -> FrameError:
    before = codec.stats.rejected[reason]
    total = codec.stats.rejected_total
    with pytest.raises(FrameError) as exc:
        fn(*args, **kw)
    assert exc.value.reason == reason, str(exc.value)
    assert codec.stats.rejected[reason] == before + 1
    assert codec.stats.rejected_total == total + 1
    assert str(exc.value)              # a message a human can read
    return exc.value


VALID_3A0 = tgprs_bytes((100, 200, 300, 400), 1)


@pytest.mark.parametrize("dlc", [0, 1, 7, 9, 64])
def test_reject_wrong_dlc(codec, dlc):
    data = (VALID_3A0 * 8)[:dlc]
    err = _expect_reject(codec, "wrong_dlc", codec.decode_raw, 0x3A0, data)
    assert f"DLC {dlc}" in str(err)


def test_reject_wrong_dlc_in_a_can_message(codec):
    msg = can.Message(arbitration_id=0x3A0, is_extended_id=False, data=VALID_3A0[:6])
    _expect_reject(codec, "wrong_dlc", codec.decode, msg)


@pytest.mark.parametrize("frame_id", [0x000, 0x123, 0x3A2, 0x7FF])
def test_reject_unknown_standard_id(codec, frame_id):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8))
    err = _expect_reject(codec, "unknown_id", codec.decode, msg)
    assert f"{frame_id:X}" in str(err)


@pytest.mark.parametrize("frame_id", [0x3A0, 0x2A1, 0x18FF00A0])
def test_reject_extended_id_even_if_its_number_is_in_the_dbc(codec, frame_id):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=True, data=VALID_3A0)
    _expect_reject(codec, "unknown_id", codec.decode, msg)


# reference.md: "unused bits 12-15, 28-31, 44-47 reserved". Bits 56-59 are NOT reserved:
# they are RR_TgPrs (High), the 12-bit RR field at 48 runs to bit 59 and byte 7 shares it
# with Control Mode (60-63). (The DBC's frame comment lists 56-59 as reserved: wrong.)
RESERVED_3A0 = [*range(12, 16), *range(28, 32), *range(44, 48)]


def _with_bit(data: bytes, bit: int) -> bytes:
    """Set Intel bit `bit` (byte bit // 8, bit bit % 8)."""
    b = bytearray(data)
    b[bit // 8] |= 1 << (bit % 8)
    return bytes(b)


@pytest.mark.parametrize("bit", RESERVED_3A0)
def test_reject_each_reserved_bit_of_0x3a0(codec, bit):
    data = _with_bit(VALID_3A0, bit)
    assert data != VALID_3A0
    _expect_reject(codec, "reserved_bits", codec.decode_raw, 0x3A0, data)


def test_0x3a0_non_reserved_bits_are_not_reserved(codec):
    # Every other bit belongs to a signal: setting it never trips the reserved-bit rule
    # (bits 61-63 give Control Mode >= 2, which is out of range, not reserved).
    assert len(set(range(64)) - set(RESERVED_3A0)) == 4 * 12 + 4
    for bit in set(range(64)) - set(RESERVED_3A0):
        try:
            codec.decode_raw(0x3A0, _with_bit(bytes(8), bit))
        except FrameError as err:
            assert bit in (61, 62, 63) and err.reason == "out_of_range", (bit, err)


def _covered_bits(codec: Codec, frame: str) -> set[int]:
    """Bits covered by a signal, from the DBC's start|length (all signals are Intel)."""
    message = codec.db.get_message_by_name(frame)
    bits = set()
    for sig in message.signals:
        assert sig.byte_order == "little_endian", sig.name
        bits |= set(range(sig.start, sig.start + sig.length))
    return bits


FRAMES_WITH_RESERVED = [f for f in ALL_FRAMES if len(_covered_bits(_CHECKOUT, f)) < 64]


def test_frames_with_reserved_bits_are_the_expected_ones():
    # The 4x16-bit frames use every bit; the others leave some reserved.
    assert set(FRAMES_WITH_RESERVED) == {"SAS_Steering", "IMU_YawRateAccel", "INS_Reference",
                                         "HCU_WheelPressure", "ESC_TgPrs", "GW_Status",
                                         "MCU_MotorTorque", "GW_MotorTorque", "GW_Reference"}


@pytest.mark.parametrize("frame", FRAMES_WITH_RESERVED)
def test_reject_reserved_bits_of_every_frame(codec, frame):
    base = codec.encode(frame, _values_at(codec, frame, "min"))
    frame_id = codec.frame_id(frame)
    for bit in sorted(set(range(64)) - _covered_bits(codec, frame)):
        # a protected frame's CRC made right again: the reserved-bit rule behind it is seen
        _expect_reject(codec, "reserved_bits", codec.decode_raw, frame_id,
                       _protect(frame_id, _with_bit(base, bit)))
        if codec.is_protected(frame):   # as it comes off the wire: integrity first
            _expect_reject(codec, "bad_crc", codec.decode_raw, frame_id, _with_bit(base, bit))


@pytest.mark.parametrize("mode", range(2, 16))
def test_reject_control_mode_2_to_15_on_decode(codec, mode):
    data = tgprs_bytes((0, 0, 0, 0), mode)
    err = _expect_reject(codec, "out_of_range", codec.decode_raw, 0x3A0, data)
    assert "Control_Mode" in str(err)


@pytest.mark.parametrize("raw", [9001, -9001, 32767, -32768])
def test_reject_steering_angle_beyond_900_deg_on_decode(codec, raw):
    # SAS_Angle: 16-bit signed, 0.1 deg per bit, [-900, 900]; raw 9001 = 900.1 deg.
    data = _protect(0xC0, raw.to_bytes(2, "little", signed=True) + bytes(6))
    err = _expect_reject(codec, "out_of_range", codec.decode_raw, 0xC0, data)
    assert "SAS_Angle" in str(err)


@pytest.mark.parametrize("raw", [9000, -9000])
def test_steering_angle_at_900_deg_is_accepted(codec, raw):
    data = _protect(0xC0, raw.to_bytes(2, "little", signed=True) + bytes(6))
    f = codec.decode_raw(0xC0, data)
    assert f.values["steering_wheel_angle"] == pytest.approx(math.copysign(900 * DEG, raw))


def test_reject_out_of_range_status_enum_on_decode(codec):
    data = bytes([5, 0, 0, 0, 0, 0, 0, 0])     # GW_Algorithm 5 (0..4 defined)
    _expect_reject(codec, "out_of_range", codec.decode_raw, 0x3B0, data)


@pytest.mark.parametrize("bar", [409.6, 500.0, 6553.6, -0.1, -100.0])
@pytest.mark.parametrize("wheel", range(4))
def test_reject_out_of_range_pressure_on_encode(codec, bar, wheel):
    pressures = [10.0, 20.0, 30.0, 40.0]
    pressures[wheel] = bar
    err = _expect_reject(codec, "out_of_range", codec.command_message, pressures,
                         ControlMode.PASSIVE)
    assert f"target_pressure_{WHEELS[wheel]}_bar" in str(err) and "bar" in str(err)


def test_out_of_range_pressure_never_reaches_the_neighbouring_signal(codec):
    """RR_TgPrs sits at bits 48-59, Control Mode at 60-63. 500 bar = raw 5000 = 0x1388
    needs 13 bits: its bit 12 would land on bit 60, turning a passive command into
    PressureControl. Without our range check cantools (strict=False) never gives a clean
    frame: it either raises a generic error (not a FrameError, not counted) or returns the
    corrupted bytes. Our codec refuses with a counted FrameError and produces no bytes."""
    message = codec.db.get_message_by_frame_id(0x3A0)
    raw_values = {"FL_TgPrs": 0, "FR_TgPrs": 0, "RL_TgPrs": 0, "RR_TgPrs": 500.0, "Control_Mode": 0}
    try:
        data = message.encode(raw_values, strict=False)
    except FrameError:  # pragma: no cover - would mean cantools grew our check
        pytest.fail("cantools raised our FrameError?")
    except Exception as err:  # cantools 45 / bitstruct: OverflowError, a bare 'out of range'
        assert not isinstance(err, FrameError)
    else:
        assert data[7] >> 4 != 0, "cantools clamped cleanly: update this test's premise"
    # Within the bit width cantools strict=False passes a value the DBC forbids, silently:
    # Control Mode 5 (reserved) goes out on the wire.
    silently = message.encode({**raw_values, "RR_TgPrs": 0, "Control_Mode": 5}, strict=False)
    assert silently[7] >> 4 == 5
    # Our codec: refused, counted, nothing encoded.
    _expect_reject(codec, "out_of_range", codec.command_message, [0, 0, 0, 500.0],
                   ControlMode.PASSIVE)
    _expect_reject(codec, "out_of_range", codec.command_message, [0, 0, 0, 0], 5)
    assert codec.stats.encoded[COMMAND_FRAME] == 0


@pytest.mark.parametrize("frame, signal, value", [
    ("SAS_Steering", "steering_wheel_angle", 900.2 * DEG),
    ("SAS_Steering", "steering_wheel_angle", -900.2 * DEG),
    ("HCU_WheelPressure", "wheel_pressure_fl_bar", 250.1),   # fits 16 bits, DBC says 250
    ("GW_Status", "algorithm", 5),      # 4 External is the last value
    ("GW_Status", "esc_active", 2),
    ("GW_Status", "cycle_counter", 65536),
    ("GW_Status", "cycle_counter", -1),
    ("WHL_SPD", "wheel_speed_fl", -0.1),
])
def test_reject_out_of_range_on_encode_other_frames(codec, frame, signal, value):
    values = _values_at(codec, frame, "min")
    values[signal] = value
    _expect_reject(codec, "out_of_range", codec.encode, frame, values)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("frame, signal", [
    (COMMAND_FRAME, "target_pressure_fl_bar"),
    (COMMAND_FRAME, "control_mode"),          # integer-valued signal given a float
    ("SAS_Steering", "steering_wheel_angle"),
    (STATUS_FRAME, "yaw_moment_demand"),
])
def test_reject_nan_and_inf_on_encode(codec, frame, signal, value):
    values = _values_at(codec, frame, "min")
    values[signal] = value
    _expect_reject(codec, "not_a_number", codec.encode, frame, values)


@pytest.mark.parametrize("frame", ALL_FRAMES)
def test_reject_missing_signal_on_encode(codec, frame):
    for sig in codec.signal_names(frame):
        values = _values_at(codec, frame, "mid")
        del values[sig]
        err = _expect_reject(codec, "missing_signal", codec.encode, frame, values)
        assert sig in str(err)


def test_unknown_signal_on_encode_is_a_key_error(codec):
    values = {**_values_at(codec, COMMAND_FRAME, "min"), "target_pressure_xx_bar": 1.0}
    with pytest.raises(KeyError, match="target_pressure_xx_bar"):
        codec.encode(COMMAND_FRAME, values)


def test_unknown_frame_name_is_a_key_error(codec):
    with pytest.raises(KeyError, match="NoSuchFrame"):
        codec.encode("NoSuchFrame", {})


def test_reject_remote_frame(codec):
    msg = can.Message(arbitration_id=0x3A0, is_extended_id=False, is_remote_frame=True, dlc=8)
    err = _expect_reject(codec, "not_a_data_frame", codec.decode, msg)
    assert "remote" in str(err)


def test_reject_error_frame(codec):
    msg = can.Message(arbitration_id=0x3A0, is_extended_id=False, is_error_frame=True,
                      data=VALID_3A0)
    err = _expect_reject(codec, "not_a_data_frame", codec.decode, msg)
    assert "error" in str(err)


def test_iter_decoded_counts_bad_frames_and_goes_on(codec):
    good = codec.command_message([1, 2, 3, 4], ControlMode.PRESSURE_CONTROL)
    stream = [good,
              can.Message(arbitration_id=0x3A0, is_extended_id=False, data=_with_bit(VALID_3A0, 12)),
              can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)),
              good]
    out = [r for _, r in iter_decoded(codec, stream)]
    assert [getattr(r, "reason", r.name if not isinstance(r, FrameError) else None) for r in out] == \
        [COMMAND_FRAME, "reserved_bits", "unknown_id", COMMAND_FRAME]
    assert codec.stats.rejected == {"reserved_bits": 1, "unknown_id": 1}
    assert codec.stats.decoded[COMMAND_FRAME] == 2


def test_0x3a0_bits_56_to_59_are_rr_high_nibble_not_reserved(codec):
    f = codec.decode_raw(0x3A0, bytes([0, 0, 0, 0, 0, 0, 0x00, 0x0F]))
    assert f.values["target_pressure_rr_bar"] == pytest.approx(0xF00 * 0.1)
    assert f.values["control_mode"] == ControlMode.PASSIVE
    assert codec.stats.rejected_total == 0


# -- end-to-end protection (alive counter + CRC) ------------------------------------------
PROTECTED = ("SAS_Steering", "IMU_YawRateAccel", "INS_Reference", "HCU_WheelPressure", "MCU_MotorTorque", "GW_MotorTorque")


@settings(max_examples=300, deadline=None, database=None)
@given(st.binary(min_size=0, max_size=16))
def test_the_codecs_table_crc_equals_crccheck_and_the_bitwise_oracle(data):
    """The codec computes the CRC byte-wise from a table it builds with crccheck; crccheck
    itself and fuzz.e2e_crc8 (bit by bit, written from the standard) must agree."""
    from crccheck.crc import Crc8SaeJ1850

    from rcp_gateway.wire.codec import crc8_sae_j1850
    assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data) == e2e_crc8(data)


def test_the_e2e_crc_is_the_catalogue_crc8_sae_j1850():
    # catalogue check value of CRC-8/SAE-J1850 over "123456789"; the oracle and crccheck agree
    from crccheck.crc import Crc8SaeJ1850
    assert e2e_crc8(b"123456789") == 0x4B == Crc8SaeJ1850.calc(b"123456789")


def test_protected_frames_are_the_project_defined_ones_with_room(codec):
    assert {f for f in ALL_FRAMES if codec.is_protected(f)} == set(PROTECTED)
    for f in ("ESC_TgPrs", "WHL_SPD"):      # documented layouts: not touched
        assert not codec.is_protected(f)


@pytest.mark.parametrize("frame", PROTECTED)
def test_encode_fills_in_the_crc_over_data_id_and_payload(codec, frame):
    values = _values_at(codec, frame, "max")
    data = codec.encode(frame, values)
    frame_id = codec.frame_id(frame)
    assert data[7] == e2e_crc8(frame_id.to_bytes(2, "little") + data[:7])
    # the data ID is in the CRC: the same payload under another protected ID is rejected
    other = next(codec.frame_id(f) for f in PROTECTED if f != frame)
    if len(codec.signal_names(frame)) and data[7] != e2e_crc8(other.to_bytes(2, "little") + data[:7]):
        _expect_reject(codec, "bad_crc", codec.decode_raw, other, data)


@pytest.mark.parametrize("frame", PROTECTED)
def test_every_single_bit_flip_of_a_protected_frame_is_a_crc_error(codec, frame):
    data = codec.encode(frame, _values_at(codec, frame, "min"))
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        _expect_reject(codec, "bad_crc", codec.decode_raw, codec.frame_id(frame), bytes(flipped))


def test_hcu_pressure_frame_keeps_its_values_in_12_bit_fields(codec):
    # 12-bit fields carry 0-250 bar at 0.1 bar exactly as the 16-bit ones did
    for bar in (0.0, 0.1, 123.4, 250.0):
        vals = {**{f"wheel_pressure_{w}_bar": bar for w in WHEELS}, "hcu_counter": 9}
        f = codec.decode(codec.message("HCU_WheelPressure", vals))
        assert all(f.values[f"wheel_pressure_{w}_bar"] == pytest.approx(bar) for w in WHEELS)
        assert f.values["hcu_counter"] == 9
