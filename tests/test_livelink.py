"""The Live Link Face corpus (fxh_data/corpora/livelink.py): takes as the app writes them, synthetic."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from fxh_cli.data import main as data_main
from fxh_data.corpora.livelink import REPRESENTATION, TakeFile, parse_take, take_file
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import InputError
from fxh_data.motion.channels import ARKIT52, LIVE_LINK_ROTATIONS
from tests.kit import LIVE_LINK_HEADER, live_link_csv, mov_bytes, noise_audio, wav_bytes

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


# --- end to end: a synthetic corpus of takes in the app's folders → prepare → validate → read back ---------

RATE = 44100  # the app's audio (audio_metadata.json)
FRAMES = 45  # 1.5 s at 30 rows a second


def _take(root, folder: str, stem: str, csv: bytes | None, audio: str = "wav", seed: int = 0) -> None:
    os.makedirs(os.path.join(root, folder), exist_ok=True)
    pcm = noise_audio(FRAMES / 30, RATE, seed)
    if csv is not None:
        with open(os.path.join(root, folder, f"{stem}.csv"), "wb") as f:
            f.write(csv)
    with open(os.path.join(root, folder, f"{stem}.{audio}"), "wb") as f:
        f.write(wav_bytes(pcm, RATE) if audio == "wav" else mov_bytes(pcm, RATE))


def _edited(numbers: np.ndarray, edit) -> bytes:
    lines = live_link_csv(numbers).decode().splitlines()
    edit(lines)
    return ("\n".join(lines) + "\n").encode()


def _cell(line: str, column: int, value: str) -> str:
    cells = line.split(",")
    cells[column] = value
    return ",".join(cells)


BAD = {  # stem → (edit of its CSV's lines, the one line its take is rejected with, after "<folder>/<stem>.csv")
    "Short_1_iPad": (lambda ls: ls.__setitem__(5, ls[5].rsplit(",", 1)[0]),
                     ":6: 62 cells, the header names 63 columns"),
    "Word_1_iPad": (lambda ls: ls.__setitem__(3, _cell(ls[3], 19, "x")), ":4: JawOpen: 'x' is not a finite number"),
    "Back_1_iPad": (lambda ls: ls.__setitem__(9, ls[7]), ":10: the timecode goes backwards after line 9 (rows 2 "
                    "frame(s) apart at 60 fps before)"),
    "Count_1_iPad": (lambda ls: ls.__setitem__(2, ls[2].replace(",61,", ",60,", 1)),
                     ":3: BlendShapeCount 60, but the header names 61 numbers after it"),
    "Missing_1_iPad": (lambda ls: ls.__setitem__(0, ls[0].replace("TongueOut", "Tongue")),
                       ": channel 'Tongue' is not in the arkit52 set"),
    "Header_1_iPad": (lambda ls: ls.insert(20, ls[0]), ":21: the header again inside the file (two takes joined?)"),
    "Huge_1_iPad": (lambda ls: ls.insert(4, "1" * 100000), ":5: a line longer than 65536 bytes; not a Live Link "
                    "Face CSV"),
}


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("llf"))
    with open(os.path.join(root, "fxh-synthetic.json"), "w") as f:
        f.write('{"synthetic": true}')
    numbers = {s: _numbers(FRAMES, seed) for seed, s in enumerate(("MySlate_8_Evans_Iphone", "Shuffled_2_Evans_Iphone",
                                                                    "Mov_3_Timothys_iPhone"))}
    _take(root, "20221022_MySlate_8", "MySlate_8_Evans_Iphone", live_link_csv(numbers["MySlate_8_Evans_Iphone"]))
    shuffled = list(np.random.default_rng(3).permutation(LIVE_LINK_HEADER[2:]))
    _take(root, "20221022_Shuffled_2", "Shuffled_2_Evans_Iphone",
          live_link_csv(numbers["Shuffled_2_Evans_Iphone"], shuffled), seed=1)
    _take(root, "20221023_Mov_3", "Mov_3_Timothys_iPhone", live_link_csv(numbers["Mov_3_Timothys_iPhone"]), "mov", 2)
    for name, text in (("take.json", '{"slate": "Mov", "take": 3, "subject": "Timothys_iPhone", "frames": 90}'),
                       ("video_metadata.json", '{"FrameRate": 60}'), ("frame_log.csv", "V,0,0,60,13:13:04:31\n")):
        with open(os.path.join(root, "20221023_Mov_3", name), "w") as f:
            f.write(text)
    for seed, (stem, (edit, _)) in enumerate(BAD.items(), 10):
        _take(root, f"bad_{stem}", stem, _edited(_numbers(FRAMES, seed), edit), seed=seed)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    code = data_main(["prepare", "--from", "livelink", root, "-o", out, "--quiet", "--json"])
    assert code == 0
    return root, numbers, out


def test_takes_prepare_validate_and_read_back_the_weights_exactly(takes):
    root, numbers, out = takes
    assert data_main(["validate", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert ds.manifest.motion == REPRESENTATION and ds.manifest.motion.channels == ARKIT52
    assert sorted(s.key for s in ds) == ["Evans_Iphone_S_MySlate_8", "Evans_Iphone_S_Shuffled_2",
                                        "Timothys_iPhone_S_Mov_3"]
    for stem, source in numbers.items():
        tf = take_file(f"{stem}.csv")
        s = ds[f"{tf.subject}_S_{tf.sequence}"]
        expected = np.float32(np.round(source[:, :52], 10))  # the CSV's 10 decimals, in Live Link (canonical) order
        assert s.motion.dtype == np.float32 and s.motion.shape == (FRAMES, 52)
        np.testing.assert_array_equal(s.motion, expected)


def test_each_bad_take_is_one_line_naming_its_file_and_row(takes):
    root, _, out = takes
    m = json.load(open(os.path.join(out, "manifest.json")))
    skipped = {s["key"]: (s["source"], s["reason"], s["message"]) for s in m["skipped"]}
    expected = {}
    for stem, (_, line) in BAD.items():
        tf, (where, message) = take_file(f"{stem}.csv"), line.split(": ", 1)
        expected[f"{tf.subject}_S_{tf.sequence}"] = (f"{os.path.basename(root)}/bad_{stem}/{stem}.csv{where}",
                                                     "unreadable", message)
    assert skipped == expected
    assert m["synthetic"] is True and m["rejected"] == []
    assert m["counts"] == {"input_sequences": 10, "written": 3, "skipped": 7}
    # the take's other files (take.json, video_metadata.json, frame_log.csv) and the marker are no inputs
    assert sum(r["count"] for r in m["ignored"]) == 3


def test_the_rate_most_takes_have_is_the_datasets_others_and_out_of_range_weights_one_line(tmp_path):
    root = str(tmp_path / "takes")
    for i, stem in enumerate(("A_1_Pat", "B_2_Pat", "E_5_Pat")):  # 60 rows a second: one timecode frame apart at 60 fps
        os.makedirs(os.path.join(root, stem))
        with open(os.path.join(root, stem, f"{stem}.csv"), "wb") as f:
            f.write(live_link_csv(_numbers(90, i), start=(1, 0, 0, 0), step=1))
        with open(os.path.join(root, stem, f"{stem}.wav"), "wb") as f:
            f.write(wav_bytes(noise_audio(1.5, RATE, i), RATE))
    numbers = _numbers(FRAMES, 7)
    numbers[12, 17] = 1.5  # JawOpen
    _take(root, "C_3_Pat", "C_3_Pat", live_link_csv(numbers))  # 30 rows a second, and a weight beyond 1
    _take(root, "D_4_Pat", "D_4_Pat", live_link_csv(_numbers(FRAMES, 8)))  # 30 rows a second
    out = str(tmp_path / "ds")
    assert data_main(["prepare", "--from", "livelink", root, "-o", out, "--quiet"]) == 0
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["fps"] == 60 and m["counts"] == {"input_sequences": 5, "written": 3, "skipped": 2}
    skipped = {s["key"]: (s["reason"], s["message"]) for s in m["skipped"]}
    assert skipped["Pat_S_C_3"] == ("out_of_range", "channel 'JawOpen', frame 12: weight 1.5 is outside the declared "
                                                    "range [0, 1]")
    assert skipped["Pat_S_D_4"][0] == "frame_rate"


def test_a_takes_wav_is_its_audio_where_its_mov_is_there_too(tmp_path):
    import soxr

    root = str(tmp_path / "takes")
    _take(root, "20221022_Both_1", "Both_1_Pat", live_link_csv(_numbers(FRAMES, 1)), "wav", seed=1)
    _take(root, "20221022_Both_1", "Both_1_Pat", None, "mov", seed=2)  # the take's video: another recording
    out = str(tmp_path / "ds")
    assert data_main(["prepare", "--from", "livelink", root, "-o", out, "--quiet"]) == 0
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["rejected"] == [{"source": "takes/20221022_Both_1/Both_1_Pat.mov", "reason": "duplicate",
                              "message": "same sequence as takes/20221022_Both_1/Both_1_Pat.wav, which is used"}]
    heard = PreparedDataset(out)["Pat_S_Both_1"].audio_full
    wav, mov = (soxr.resample(noise_audio(FRAMES / 30, RATE, seed), RATE, 16000, quality="VHQ") for seed in (1, 2))
    assert np.abs(heard - wav[:len(heard)]).max() < 1e-3 < np.abs(heard - mov[:len(heard)]).max()


def test_a_mov_without_pyav_is_one_line_naming_the_extra(tmp_path):
    import subprocess
    import sys

    root, out = str(tmp_path / "takes"), str(tmp_path / "ds")
    _take(root, "20221023_Mov_3", "Mov_3_Pat", live_link_csv(_numbers(FRAMES, 3)), "mov", seed=3)
    _take(root, "20221023_Wav_4", "Wav_4_Pat", live_link_csv(_numbers(FRAMES, 4)), "wav", seed=4)
    script = ("import sys; sys.modules['av'] = None  # PyAV not installed\n"
              "from fxh_cli.data import main; sys.exit(main(sys.argv[1:]))")
    r = subprocess.run([sys.executable, "-c", script, "prepare", "--from", "livelink", root, "-o", out, "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert [(s["key"], s["source"], s["message"]) for s in m["skipped"]] == [(
        "Pat_S_Mov_3", "takes/20221023_Mov_3/Mov_3_Pat.mov", "the take's audio is in this .mov: reading it needs PyAV "
        "(pip install 'fxh[livelink]'), or put the audio beside it as a .wav of the same name")]
    assert m["counts"]["written"] == 1
