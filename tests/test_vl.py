import struct

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from kit import (
    FRAME,
    FUZZ,
    mutated,
    outcome,
    vl_bytes,
)

from fxh_data.errors import InputError
from fxh_data.io.vl import decode_vl, encode_vl


def test_decode_matches_bytes_written_by_struct():
    values = np.random.default_rng(0).normal(0, 100, (23370, 3)).astype(np.float32)
    data = vl_bytes(values)
    assert len(data) == 280_444
    out = decode_vl(data, "x.vl", expected_vertices=23370)
    assert out.dtype == np.float32 and out.shape == (23370, 3)
    np.testing.assert_array_equal(out, values)


def test_encode_is_the_struct_layout():
    values = np.array([[1.5, -2.0, 3.25], [0.0, 1e-3, -7.0]], np.float32)
    assert encode_vl(values) == struct.pack("<I6f", 2, 1.5, -2.0, 3.25, 0.0, 1e-3, -7.0)


@pytest.mark.parametrize("data, needle", [
    (b"", "too short"),
    (struct.pack("<I", 3) + b"\0" * 35, "header says 3 vertices"),          # truncated
    (struct.pack("<I", 3) + b"\0" * 37, "header says 3 vertices"),          # padded
    (struct.pack("<I", 2**31) + b"\0" * 36, "2147483648 vertices"),        # absurd count, no allocation
])
def test_bad_sizes_name_the_file(data, needle):
    with pytest.raises(InputError) as e:
        decode_vl(data, "faces01.tgz:faces/F1/01.tar:frame_007.vl")
    assert needle in str(e.value) and str(e.value).startswith("faces01.tgz:faces/F1/01.tar:frame_007.vl: ")


def test_vertex_count_against_template():
    with pytest.raises(InputError) as e:
        decode_vl(vl_bytes(np.zeros((4, 3))), "f.vl", expected_vertices=5)
    assert e.value.reason == "vertex_count"


@FUZZ
@given(st.one_of(st.binary(max_size=120), mutated(vl_bytes(FRAME))))
@example(vl_bytes(FRAME))
@example(struct.pack("<I", 2**32 - 1) + bytes(12))
def test_decode_vl(data):
    got = outcome(decode_vl, data, "f.vl")
    if isinstance(got, InputError):
        return
    assert got.dtype == np.float32 and got.shape == ((len(data) - 4) // 12, 3)
    if data == vl_bytes(FRAME):
        np.testing.assert_array_equal(got, FRAME)
