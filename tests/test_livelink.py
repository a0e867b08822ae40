"""The Live Link Face corpus (fxh_data/corpora/livelink.py): takes as the app writes them, synthetic."""

from __future__ import annotations

import numpy as np
import pytest

from fxh_data.corpora.livelink import TakeFile, parse_take, take_file
from fxh_data.errors import InputError
from fxh_data.motion.channels import ARKIT52, LIVE_LINK_ROTATIONS
from tests.kit import LIVE_LINK_HEADER, live_link_csv

SRC = "MySlate_3_Timothys_iPhone.csv"


def _numbers(t: int = 7, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(0, 1, (t, 52)), rng.uniform(-0.5, 0.5, (t, 9))], axis=1)


def test_take_parses_weights_rotations_and_rate():
    numbers = _numbers()
    take = parse_take(live_link_csv(numbers), SRC)
    assert take.names == ARKIT52 and take.rotation_names == LIVE_LINK_ROTATIONS
    assert take.weights.dtype == np.float32 and take.weights.shape == (7, 52)
    np.testing.assert_array_equal(take.weights, np.float32(np.round(numbers[:, :52], 10)))
    np.testing.assert_array_equal(take.rotations, np.float32(np.round(numbers[:, 52:], 10)))
    assert (take.timecode_rate, take.step, take.fps, take.first) == (60, 2, 30, "13:13:04:31.652")
    assert take.frames.tolist() == [((13 * 60 + 13) * 60 + 4) * 60 + 31 + 2 * t for t in range(7)]


def test_take_at_a_30_fps_timecode_one_frame_apart():
    take = parse_take(live_link_csv(_numbers(40), start=(0, 0, 0, 0), rate=30, step=1), SRC)
    assert (take.timecode_rate, take.step, take.fps) == (30, 1, 30)


def test_columns_in_another_order_read_the_same_by_name():
    numbers = _numbers()
    shuffled = list(np.random.default_rng(5).permutation(LIVE_LINK_HEADER[2:]))
    a, b = parse_take(live_link_csv(numbers), SRC), parse_take(live_link_csv(numbers, shuffled), SRC)
    assert b.names == tuple(c for c in shuffled if c in ARKIT52)
    order = [b.names.index(n) for n in ARKIT52]
    np.testing.assert_array_equal(b.weights[:, order], a.weights)
    np.testing.assert_array_equal(b.rotations[:, [b.rotation_names.index(n) for n in LIVE_LINK_ROTATIONS]],
                                  a.rotations)


def _lines(numbers=None) -> list[str]:
    return live_link_csv(_numbers() if numbers is None else numbers).decode().splitlines()


def _bad(lines: list[str]) -> str:
    with pytest.raises(InputError) as exc:
        parse_take(("\n".join(lines) + "\n").encode(), SRC)
    return str(exc.value)


def test_hostile_rows_each_one_line_naming_the_file_and_row():
    lines = _lines()
    short = lines.copy()
    short[3] = short[3].rsplit(",", 1)[0]
    assert _bad(short) == f"{SRC}:4: 62 cells, the header names 63 columns"
    word = lines.copy()
    cells = word[2].split(",")
    cells[19] = "abc"  # JawOpen
    word[2] = ",".join(cells)
    assert _bad(word) == f"{SRC}:3: JawOpen: 'abc' is not a finite number"
    nan = lines.copy()
    cells = nan[5].split(",")
    cells[60] = "nan"
    nan[5] = ",".join(cells)
    assert _bad(nan) == f"{SRC}:6: RightEyeYaw: 'nan' is not a finite number"
    back = lines.copy()
    back[4], back[5] = back[5], back[4]
    before = "(rows 2 frame(s) apart at 60 fps before)"
    assert _bad(back) == f"{SRC}:5: the timecode skips 2 timecode frame(s) after line 4 {before}"
    swapped = lines[:3] + [lines[2]] + lines[3:]
    assert _bad(swapped) == f"{SRC}:4: the timecode goes backwards after line 3 {before}"
    count = lines.copy()
    count[2] = count[2].replace(",61,", ",52,", 1)
    assert _bad(count) == f"{SRC}:3: BlendShapeCount 52, but the header names 61 numbers after it"
    again = lines[:4] + [lines[0]] + lines[4:]
    assert _bad(again) == f"{SRC}:5: the header again inside the file (two takes joined?)"
    huge = lines[:2] + ["0" * 70000] + lines[2:]
    assert _bad(huge) == f"{SRC}:3: a line longer than 65536 bytes; not a Live Link Face CSV"
    tc = lines.copy()
    tc[1] = "13:13:4:31.652" + tc[1][15:]
    assert _bad(tc) == f"{SRC}:2: timecode '13:13:4:31.652' is not HH:MM:SS:FF.fff"


def test_hostile_headers_name_the_channel():
    lines = _lines()
    missing = lines.copy()
    missing[0] = missing[0].replace("JawOpen", "JawOpenX")
    assert _bad(missing) == f"{SRC}: channel 'JawOpenX' is not in the arkit52 set"
    header = lines[0].split(",")
    dropped = [",".join(c for i, c in enumerate(line.split(",")) if i != 19) for line in lines]
    dropped = [dropped[0]] + [d.replace(",61,", ",60,", 1) for d in dropped[1:]]
    assert header[19] == "JawOpen"
    assert _bad(dropped) == f"{SRC}: channel 'JawOpen' of the arkit52 set is missing"
    twice = lines.copy()
    twice[0] = twice[0].replace("MouthClose", "JawOpen")
    assert _bad(twice) == f"{SRC}: column 'JawOpen' is given twice (columns 20 and 21)"
    assert _bad(["Frame,BlendShapeCount"] + lines[1:]) == (
        f"{SRC}:1: the header starts 'Frame,BlendShapeCount', not 'Timecode,BlendShapeCount': not a Live Link Face CSV")
    assert _bad(lines[:1]) == f"{SRC}: no frames: the header and no rows"


def test_take_file_names():
    assert take_file("MySlate_3_Timothys_iPhone.csv") == TakeFile("MySlate", 3, "Timothys_iPhone", "", "csv")
    assert take_file("HH_Neutral_Rotation_1_iPhone12Pro_cal.csv") == TakeFile("HH_Neutral_Rotation", 1,
                                                                               "iPhone12Pro", "_cal", "csv")
    assert take_file("MySlate_8_Evans_Iphone.mov").sequence == "MySlate_8"
    assert take_file("frame_log.csv") is None and take_file("take.json") is None
