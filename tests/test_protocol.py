"""The rig's protocol codec and the device parameter file (no sockets: see test_hardware.py)."""

from __future__ import annotations

import math
import struct
import zlib

import pytest
from hypothesis import given, settings, strategies as st

from controller.devices.device_params import (
    DeviceParamsError, default_device_params_text, device_params_from_toml, load_device_params, parse_address,
)
from controller.interface import protocol as proto

finite_mpa = st.floats(min_value=0.0, max_value=1.0, allow_nan=False, allow_infinity=False)
u32 = st.integers(min_value=0, max_value=proto.U32_MAX)


def _command(**kw) -> proto.Command:
    base = dict(seq=7, session=0xDEADBEEF, time_us=123456789, pressure_mpa=(0.1, 0.2, 0.3, 0.4, 0.5, 0.0))
    base.update(kw)
    return proto.Command(**base)


def test_command_layout_is_the_documented_one():
    """docs/protocol.md: big-endian, magic, version, kind, seq, session, time, flags, 6 x f32, CRC-32."""
    data = proto.encode_command(_command(vent=True))
    assert len(data) == proto.COMMAND_SIZE == 52
    assert data[:2] == b"AG" and data[2] == 1 and data[3] == proto.KIND_COMMAND
    assert struct.unpack_from(">I", data, 4)[0] == 7
    assert struct.unpack_from(">I", data, 8)[0] == 0xDEADBEEF
    assert struct.unpack_from(">Q", data, 12)[0] == 123456789
    assert struct.unpack_from(">H", data, 20)[0] == proto.FLAG_VENT
    assert struct.unpack_from(">6f", data, 24) == pytest.approx((0.1, 0.2, 0.3, 0.4, 0.5, 0.0), abs=1e-7)
    assert struct.unpack_from(">I", data, 48)[0] == zlib.crc32(data[:48])


def test_the_worked_example_of_the_protocol_document():
    data = proto.encode_command(_command(vent=True))
    assert data.hex() == ("414701010000000" "7deadbeef00000000075bcd1500010000"
                          "3dcccccd3e4ccccd3e99999a3ecccccd3f00000000000000" "a89a931e")
    assert zlib.crc32(b"123456789") == 0xCBF43926  # the CRC-32 the document names


def test_state_layout_is_the_documented_one():
    st_ = proto.State(5, 9, 1000, 4, 250, 4, 1, proto.STATUS_VENTED, proto.FAULT_SUPPLY, 1.5, 0.25, None)
    data = proto.encode_state(st_)
    assert len(data) == proto.STATE_SIZE == 76
    assert data[3] == proto.KIND_STATE
    assert struct.unpack_from(">IIQIIII", data, 4) == (5, 9, 1000, 4, 250, 4, 1)
    assert struct.unpack_from(">HH", data, 36) == (proto.STATUS_VENTED, proto.FAULT_SUPPLY)
    assert struct.unpack_from(">2f", data, 40) == (1.5, 0.25)
    assert all(math.isnan(x) for x in struct.unpack_from(">6f", data, 48))
    assert struct.unpack_from(">I", data, 72)[0] == zlib.crc32(data[:72])
    back = proto.decode_state(data)
    assert back.pressure_mpa is None and back.vented and back.faults == proto.FAULT_SUPPLY


@given(seq=u32, session=u32, p=st.tuples(*[finite_mpa] * 6), vent=st.booleans(), reset=st.booleans())
def test_command_round_trip(seq, session, p, vent, reset):
    back = proto.decode_command(proto.encode_command(proto.Command(seq, session, 42, p, vent, reset)))
    assert (back.seq, back.session, back.vent, back.reset) == (seq, session, vent, reset)
    assert back.pressure_mpa == pytest.approx(p, rel=1e-6, abs=1e-9)


@given(st.binary(max_size=200))
def test_random_bytes_are_rejected_with_a_named_check(data):
    for decode in (proto.decode_command, proto.decode_state):
        try:
            decode(data)
        except proto.ProtocolError as error:
            assert error.check in ("size", "magic", "version", "kind", "crc", "value")


@given(i=st.integers(min_value=0, max_value=proto.COMMAND_SIZE - 1), flip=st.integers(min_value=1, max_value=255))
def test_any_corrupted_byte_is_caught(i, flip):
    data = bytearray(proto.encode_command(_command()))
    data[i] ^= flip
    with pytest.raises(proto.ProtocolError):
        proto.decode_command(bytes(data))


def _resealed(body: bytes) -> bytes:
    return body + struct.pack(">I", zlib.crc32(body))


def test_wrong_version_kind_and_values_are_refused_even_with_a_good_crc():
    good = proto.encode_command(_command())
    with pytest.raises(proto.ProtocolError) as e:
        proto.decode_command(_resealed(good[:2] + bytes([2]) + good[3:-4]))
    assert e.value.check == "version"
    with pytest.raises(proto.ProtocolError) as e:
        proto.decode_command(_resealed(good[:3] + bytes([proto.KIND_STATE]) + good[4:-4]))
    assert e.value.check == "kind"
    nan = good[:24] + struct.pack(">f", math.nan) + good[28:-4]
    with pytest.raises(proto.ProtocolError) as e:
        proto.decode_command(_resealed(nan))
    assert e.value.check == "value"
    with pytest.raises(proto.ProtocolError) as e:
        proto.decode_command(_resealed(good[:20] + struct.pack(">H", 0x80) + good[22:-4]))
    assert e.value.check == "value"
    with pytest.raises(ValueError):
        proto.encode_command(_command(pressure_mpa=(math.nan,) * 6))


@given(st.lists(st.one_of(st.floats(), st.integers(-10, 10), st.text(max_size=3)), max_size=8),
       st.floats(min_value=0.01, max_value=1.0))
def test_clamp_keeps_every_setpoint_within_zero_and_the_limit(values, limit):
    p, vent = proto.clamp_setpoints(values, limit)
    assert len(p) == 6 and all(0.0 <= x <= limit for x in p)
    numbers_ok = len(values) == 6 and all(not isinstance(v, str) and math.isfinite(v) for v in values)
    assert vent == (not numbers_ok)
    if vent:
        assert p == (0.0,) * 6


def test_sequence_numbers_wrap():
    assert proto.seq_newer(1, 0) and not proto.seq_newer(0, 1) and not proto.seq_newer(5, 5)
    assert proto.seq_newer(2, proto.U32_MAX) and proto.seq_gap(2, proto.U32_MAX) == 2
    assert not proto.seq_newer(proto.U32_MAX, 2)


# ------------------------------------------------------------------ device parameter file
def test_default_device_params_describe_a_consistent_rig():
    dp = load_device_params()
    assert dp.link.command_timeout_s == 0.1 and dp.link.state_timeout_s == 0.05  # the rules
    assert dp.regulators.pressure_limit_mpa == 0.5
    reg = dp.regulators
    lsb_mpa = (reg.output_range_v[1] - reg.output_range_v[0]) / (2 ** reg.dac_bits - 1) / reg.volts_per_mpa
    for p in (0.0, 0.123, 0.5):
        assert abs(reg.mpa(reg.volts(p)) - p) <= lsb_mpa / 2 + 1e-12
    pots = dp.potentiometers
    lsb_rad = (pots.adc_range_v[1] - pots.adc_range_v[0]) / (2 ** pots.adc_bits - 1) / pots.hip.volts_per_rad
    for name in ("hip", "knee"):
        lo, hi = getattr(pots, name).calibrated_range_rad
        for a in (lo, 0.5 * (lo + hi), hi):
            value, ok = pots.sample(name, a)
            assert ok and abs(value - a) <= lsb_rad / 2 + 1e-12


@pytest.mark.parametrize("edit, field", [
    (("state_timeout_s = 0.05", "state_timeout_s = 0.001"), "state_timeout_s"),
    (("pressure_limit_mpa = 0.5", "pressure_limit_mpa = 0.95"), "pressure_limit_mpa"),
    (("calibrated_range_rad = [-0.10, 1.35]", "calibrated_range_rad = [1.35, -0.10]"), "calibrated_range_rad"),
    (("calibrated_range_rad = [-0.10, 1.35]", "calibrated_range_rad = [-0.10, 5.0]"), "adc_range_v"),
    (("dac_bits = 16", "dac_bits = 16\nvolts_per_bar = 1"), "volts_per_bar"),
    (('address = "127.0.0.1:47100"', 'address = "127.0.0.1:99999"'), "99999"),
])
def test_bad_device_params_are_refused_in_one_line_naming_the_field(edit, field):
    text = default_device_params_text()
    assert edit[0] in text
    with pytest.raises(DeviceParamsError) as e:
        device_params_from_toml(text.replace(edit[0], edit[1]), "rig.toml")
    message = str(e.value)
    assert "\n" not in message and field in message and "rig.toml" in message


def test_addresses_parse():
    assert parse_address("127.0.0.1:5000") == ("127.0.0.1", 5000)
    assert parse_address(":5001") == ("127.0.0.1", 5001)
    with pytest.raises(ValueError):
        parse_address("localhost:port")
