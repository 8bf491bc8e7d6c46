"""The WIMU payload layout (docs/wimu-packet.md) and the paper's range check."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.devices import wimu_packet
from app.contracts.channels import CHANNEL_NAMES

MID_CODES = [10, -20, 256, 2211, 2300, 2100, 2212, 2200, 2250, 600, -100, -500, 1229]


def test_payload_is_30_bytes_in_channel_order():
    assert wimu_packet.PAYLOAD_BYTES == 30
    assert wimu_packet.PAYLOAD_DTYPE.names == ("unit_id", "sequence") + CHANNEL_NAMES


def test_layout_matches_the_documented_bytes():
    payload = wimu_packet.encode_payload(0x1234, 0xBEEF, MID_CODES)
    assert payload.hex(" ") == (
        "12 34 be ef "                      # unit id, sequence
        "00 0a ff ec 01 00 "                # acc x, y, z (int16)
        "08 a3 08 fc 08 34 08 a4 08 98 08 ca "  # gyro 440 x y z, 2000 x y z (uint16)
        "02 58 ff 9c fe 0c "                # mag x, y, z (int16)
        "04 cd")                            # temperature ADC code


def test_round_trip():
    sample = wimu_packet.decode_payload(wimu_packet.encode_payload(7, 65535, MID_CODES))
    assert (sample.unit_id, sample.sequence) == (7, 65535)
    assert sample.codes.dtype == np.int32
    assert sample.codes.tolist() == MID_CODES


def test_sequence_wraps_to_16_bits():
    assert wimu_packet.decode_payload(wimu_packet.encode_payload(1, 65537, MID_CODES)).sequence == 1


@pytest.mark.parametrize("size", [0, 29, 31, 60])
def test_wrong_length_is_a_clear_error(size):
    with pytest.raises(wimu_packet.PayloadError, match="expected 30"):
        wimu_packet.decode_payload(bytes(size))


def test_codes_that_do_not_fit_the_wire_type_are_refused():
    codes = list(MID_CODES)
    codes[3] = -1   # a gyro ADC code travels as uint16
    with pytest.raises(wimu_packet.PayloadError, match="gyro_x_440"):
        wimu_packet.encode_payload(1, 0, codes)


def test_wrong_code_count_is_a_clear_error():
    with pytest.raises(wimu_packet.PayloadError, match=r"expected \(n, 13\)"):
        wimu_packet.encode_payload(1, 0, MID_CODES[:12])


def test_batch_decode_of_many_payloads():
    codes = np.tile(np.array(MID_CODES), (5, 1))
    codes[:, 3] = np.arange(5)
    blob = wimu_packet.encode_payloads(9, np.arange(100, 105), codes)
    unit_ids, sequences, decoded = wimu_packet.decode_payloads(blob)
    assert unit_ids.tolist() == [9] * 5
    assert sequences.tolist() == list(range(100, 105))
    assert np.array_equal(decoded, codes)
    with pytest.raises(wimu_packet.PayloadError, match="multiple of 30"):
        wimu_packet.decode_payloads(blob[:-1])


@pytest.mark.parametrize("channel, code", [
    ("acc_x", 512), ("acc_y", -513), ("gyro_z_440", 4096), ("gyro_x_2000", 65535),
    ("mag_x", -4096), ("mag_z", 2048), ("temp", 0), ("temp", 3000),
])
def test_out_of_range_field_rejects_the_packet_by_reason(channel, code):
    codes = np.array([MID_CODES, MID_CODES])
    codes[1, CHANNEL_NAMES.index(channel)] = code
    assert wimu_packet.range_reject_reasons(codes) == [(1, f"range:{channel}")]


@pytest.mark.parametrize("channel", CHANNEL_NAMES)
def test_range_edges_are_accepted(channel):
    lo, hi = wimu_packet.CODE_RANGES[channel]
    codes = np.array([MID_CODES, MID_CODES])
    codes[0, CHANNEL_NAMES.index(channel)] = lo
    codes[1, CHANNEL_NAMES.index(channel)] = hi
    assert wimu_packet.range_reject_reasons(codes) == []


def test_several_bad_fields_count_once_by_the_first():
    codes = np.array([MID_CODES])
    codes[0, CHANNEL_NAMES.index("mag_y")] = -4096
    codes[0, CHANNEL_NAMES.index("acc_z")] = 600
    assert wimu_packet.range_reject_reasons(codes) == [(0, "range:acc_z")]


def test_temperature_range_is_minus_40_to_85_degC():
    lo, hi = wimu_packet.CODE_RANGES["temp"]
    to_degC = lambda code: ((code - wimu_packet.TEMP_ZERO_DEGC_CODE)  # noqa: E731
                            / wimu_packet.TEMP_SENSITIVITY_LSB_PER_DEGC)
    assert -40.0 <= to_degC(lo) < -39.9 and 84.9 < to_degC(hi) <= 85.0


_wire_codes = st.tuples(*(
    st.integers(*(np.iinfo(np.dtype(wimu_packet.PAYLOAD_DTYPE[name])).min,
                  np.iinfo(np.dtype(wimu_packet.PAYLOAD_DTYPE[name])).max))
    for name in CHANNEL_NAMES))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), _wire_codes)
def test_round_trip_of_any_wire_codes(unit_id, seq, codes):
    sample = wimu_packet.decode_payload(wimu_packet.encode_payload(unit_id, seq, list(codes)))
    assert (sample.unit_id, sample.sequence, tuple(sample.codes.tolist())) == (unit_id, seq, codes)
