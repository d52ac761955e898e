"""The I/O cards' pure arithmetic: DAC codes and voltages, counter wrap-around."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rehabpm.hardware.cards import (
    CardError,
    dac_code_one,
    dac_codes,
    dac_codes_list,
    dac_volts,
    dac_volts_one,
    wrap_count_one,
    wrap_counts,
)
from rehabpm.robot import DAC_RANGES_V

BIPOLAR_5 = (-5.0, 5.0)
LSB_12_BIPOLAR_5 = 10.0 / 4096


# --------------------------------------------------------------------------- #
# DAC codes
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("volts", "code"),
    [
        (0.0, 2048),
        (-5.0, 0),
        (5.0, 4095),  # hi itself saturates at the top code
        (2.5, 3072),
        (-2.5, 1024),
        (5.0 - LSB_12_BIPOLAR_5, 4095),
        (-7.0, 0),
        (9.0, 4095),
        (-1e12, 0),
        (1e12, 4095),
        (-5.0 + 0.6 * LSB_12_BIPOLAR_5, 1),
        (-5.0 + 0.4 * LSB_12_BIPOLAR_5, 0),
        (0.6 * LSB_12_BIPOLAR_5, 2049),
        (0.4 * LSB_12_BIPOLAR_5, 2048),
        (-0.6 * LSB_12_BIPOLAR_5, 2047),
        (-0.4 * LSB_12_BIPOLAR_5, 2048),
        (5.0 - 1.6 * LSB_12_BIPOLAR_5, 4094),
        (5.0 - 1.4 * LSB_12_BIPOLAR_5, 4095),
    ],
)
def test_dac_codes_12_bit_bipolar(volts: float, code: int) -> None:
    out = dac_codes(np.array([volts]), bits=12, range_v=BIPOLAR_5)
    assert out.dtype == np.int32
    assert out.tolist() == [code]


@pytest.mark.parametrize(
    ("bits", "range_v", "volts", "codes"),
    [
        (12, (0.0, 10.0), [0.0, 5.0, 10.0, -1.0, 2.5], [0, 2048, 4095, 0, 1024]),
        (12, (0.0, 5.0), [0.0, 2.5, 5.0, 6.0], [0, 2048, 4095, 4095]),
        (12, (-10.0, 10.0), [-10.0, 0.0, 5.0, 10.0], [0, 2048, 3072, 4095]),
        (16, (-10.0, 10.0), [-10.0, 0.0, 10.0], [0, 32768, 65535]),
        (8, (-5.0, 5.0), [-5.0, 0.0, 5.0], [0, 128, 255]),
    ],
)
def test_dac_codes_other_ranges(bits, range_v, volts, codes) -> None:
    assert dac_codes(np.array(volts), bits=bits, range_v=range_v).tolist() == codes


def test_dac_codes_keeps_shape() -> None:
    volts = np.array([[0.0, 2.5], [-5.0, 5.0]])
    codes = dac_codes(volts, bits=12, range_v=BIPOLAR_5)
    assert codes.shape == (2, 2)
    assert codes.tolist() == [[2048, 3072], [0, 4095]]


@pytest.mark.parametrize(
    ("code", "volts"),
    [(0, -5.0), (2048, 0.0), (3072, 2.5), (4095, 5.0 - LSB_12_BIPOLAR_5), (1, -5.0 + 10 / 4096)],
)
def test_dac_volts_12_bit_bipolar(code: int, volts: float) -> None:
    out = dac_volts(np.array([code]), bits=12, range_v=BIPOLAR_5)
    assert out.dtype == np.float64
    assert out[0] == pytest.approx(volts, abs=1e-15)


@st.composite
def range_and_volts(draw, top_half_lsb: bool) -> tuple[int, tuple[float, float], float]:
    bits = draw(st.sampled_from([8, 12, 16]))
    lo, hi = draw(st.sampled_from(DAC_RANGES_V))
    lsb = (hi - lo) / 2**bits
    if top_half_lsb:
        v = draw(st.floats(hi - lsb / 2, hi))
    else:
        v = draw(st.floats(lo, hi - lsb / 2, exclude_max=True))
    return bits, (lo, hi), v


@given(range_and_volts(top_half_lsb=False))
def test_dac_round_trip_within_half_an_lsb(case) -> None:
    bits, range_v, v = case
    lsb = (range_v[1] - range_v[0]) / 2**bits
    back = dac_volts(
        dac_codes(np.array([v]), bits=bits, range_v=range_v), bits=bits, range_v=range_v
    )
    assert abs(back[0] - v) <= lsb / 2 * (1 + 1e-9)


@given(range_and_volts(top_half_lsb=True))
def test_dac_round_trip_in_the_top_half_lsb_is_within_one_lsb(case) -> None:
    # hi saturates at the top code (hi - 1 LSB), so the last half LSB is off by up to 1 LSB.
    bits, range_v, v = case
    lsb = (range_v[1] - range_v[0]) / 2**bits
    codes = dac_codes(np.array([v]), bits=bits, range_v=range_v)
    assert codes[0] == 2**bits - 1
    back = dac_volts(codes, bits=bits, range_v=range_v)
    assert abs(back[0] - v) <= lsb * (1 + 1e-9)


@pytest.mark.parametrize(
    ("volts", "message"),
    [
        ([0.0, 1.0, np.nan, 2.0], "analog output: channel 2 value nan is not finite"),
        ([np.inf, 0.0, 0.0, 0.0], "analog output: channel 0 value inf is not finite"),
        ([0.0, 0.0, 0.0, -np.inf], "analog output: channel 3 value -inf is not finite"),
        ([0.0, np.nan, np.inf, 0.0], "analog output: channel 1 value nan is not finite"),
    ],
)
def test_dac_codes_refuses_non_finite(volts, message) -> None:
    with pytest.raises(CardError) as info:
        dac_codes(np.array(volts), bits=12, range_v=BIPOLAR_5)
    assert str(info.value) == message
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------------------- #
# Counter wrap-around
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("bits", "counts", "expected"),
    [
        (32, -1, 2**32 - 1),
        (32, 2**32, 0),
        (32, 2**32 + 5, 5),
        (32, 0, 0),
        (32, 2**31, 2**31),
        (32, -(2**31), 2**31),
        (32, -(2**32) - 3, 2**32 - 3),
        (16, -1, 65535),
        (16, 65536, 0),
        (16, 70000, 70000 - 65536),
    ],
)
def test_wrap_counts(bits: int, counts: int, expected: int) -> None:
    out = wrap_counts(np.array([counts], dtype=np.int64), bits)
    assert out.dtype == np.uint32
    assert out.tolist() == [expected]
    assert wrap_count_one(counts, bits) == expected  # the cycle's plain-int form agrees


def test_wrap_counts_array() -> None:
    out = wrap_counts(np.array([-1, 0, 1, 2**32 + 7]), 32)
    assert out.dtype == np.uint32
    assert out.tolist() == [2**32 - 1, 0, 1, 7]


INT62 = st.integers(-(2**62), 2**62 - 1)  # a + b stays inside int64


@given(INT62, INT62)
def test_wrap_counts_is_additive_mod_2_32(a: int, b: int) -> None:
    lhs = wrap_counts(np.array([a + b], dtype=np.int64), 32)
    rhs = (int(wrap_counts(np.array([a], dtype=np.int64), 32)[0]) + b) % 2**32
    assert lhs.dtype == np.uint32
    assert int(lhs[0]) == rhs
    assert int(lhs[0]) == (a + b) % 2**32


@pytest.mark.parametrize("bits", [33, 64])
def test_wrap_counts_refuses_counters_wider_than_the_card(bits: int) -> None:
    with pytest.raises(CardError, match="1 to 32 bits"):
        wrap_counts(np.array([-1, 5], dtype=np.int64), bits)


@settings(max_examples=200, deadline=None)
@given(volts=st.lists(st.floats(-20.0, 20.0), min_size=1, max_size=8))
def test_dac_codes_list_is_the_one_channel_arithmetic_bit_for_bit(volts) -> None:
    for bits, (lo, hi) in ((12, (-5.0, 5.0)), (16, (0.0, 10.0))):
        codes, out = dac_codes_list(volts, bits, lo, hi)
        assert codes == [dac_code_one(v, bits, lo, hi) for v in volts]
        assert out == [dac_volts_one(c, bits, lo, hi) for c in codes]
