"""The table-driven corpus: a MEAD-style table (2 subjects, 3 emotions × 2 intensities, tiny
meshes in every frames format) → prepare → validate → fxh-train (tiny) → fxh-predict --emotion
--intensity; bad rows reported by line, the rest prepared. Against hostile tables and frames
files: the table is parsed once per run (not once per row), a bad cell or record costs its row only
and is named by its file line, messages escape once, and an ``.npz`` is read with the bounds of an
``.npy`` (a deflate bomb, a header claiming 10⁹ frames or a file that is no zip costs its row, in
bounded memory)."""

import csv
import functools
import hashlib
import io
import json
import os
import struct
import subprocess
import sys
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from kit import (
    PRINT_PEAK_KIB,
    frames_around,
    mdd_by_hand,
    mutated,
    noise_audio,
    obj_bytes,
    pc2_by_hand,
    ply_ascii,
    small_face,
    wav_bytes,
)

from fxh_cli.data import main as data_main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.shards import npy_header, read_npy_header
from fxh_data.dataset.summary import summarise
from fxh_data.errors import InputError
from fxh_data.io.archive import MAX_MEMBER_BYTES
from fxh_data.io.npz import npz_member
from fxh_data.io.pointcache import read_point_cache

SUBJECTS = ("M003", "W009")
EMOTIONS = ("angry", "happy", "neutral")
INTENSITIES = (1, 2)
FPS = 25
VERTICES = 30
# frames formats, one per (emotion, intensity): a folder of OBJ, of PLY, .npy (T, V, 3), .npz (T, 3V), .pc2, .mdd
FORMATS = ("obj", "ply", "npy", "npz", "pc2", "mdd")
SPLIT = {("neutral", 2): "val", ("happy", 2): "test"}  # the rest train


def _frames_count(i: int) -> int:
    return 6 + i  # 6…11 frames: every sequence its own length


def _write(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def build_mead(root: str) -> dict:
    """The corpus and its table; returns {(subject, sequence): (frames float32, audio int16, template float64)}
    and the table's path under 'table'."""
    rows, expected = [], {}
    for s_index, subject in enumerate(SUBJECTS):
        template, faces = small_face(seed=10 + s_index, n=VERTICES)
        _write(f"{root}/{subject}/template.obj", obj_bytes(template, faces))
        i = 0
        for emotion in EMOTIONS:
            for intensity in INTENSITIES:
                seq = f"{emotion}_{intensity}_001"
                t = _frames_count(i)
                frames = frames_around(template, t, seed=100 * s_index + i)
                fmt = FORMATS[i]
                base = f"{subject}/{seq}"
                if fmt in ("obj", "ply"):
                    for n in range(t):  # numbered from 1, names that sort wrongly as text
                        mesh = obj_bytes(frames[n], faces) if fmt == "obj" else ply_ascii(frames[n], faces)
                        _write(f"{root}/{base}/f{n + 1}.{fmt}", mesh)
                    _write(f"{root}/{base}/notes.txt", b"not a frame")
                    frames_cell = base
                elif fmt == "npy":
                    frames_cell = f"{base}.npy"
                    os.makedirs(os.path.dirname(f"{root}/{frames_cell}"), exist_ok=True)
                    np.save(f"{root}/{frames_cell}", frames)
                elif fmt == "npz":
                    frames_cell = f"{base}.npz"
                    np.savez(f"{root}/{frames_cell}", verts=frames.reshape(t, -1))
                elif fmt == "pc2":
                    frames_cell = f"{base}.pc2"
                    _write(f"{root}/{frames_cell}", pc2_by_hand(frames))
                else:
                    frames_cell = f"{base}.mdd"
                    _write(f"{root}/{frames_cell}", mdd_by_hand(frames, FPS))
                pcm = (noise_audio(t / FPS, 16000, seed=s_index * 10 + i) * 20000).astype(np.int16)
                _write(f"{root}/audio/{subject}_{seq}.wav", wav_bytes(pcm, 16000))
                rows.append({"subject": subject, "sequence": seq, "frames": frames_cell,
                             "audio": f"audio/{subject}_{seq}.wav", "template": f"{subject}/template.obj", "fps": FPS,
                             "emotion": emotion, "intensity": intensity, "sentence": 1 if emotion == "neutral" else "",
                             "split": SPLIT.get((emotion, intensity), "train")})
                expected[subject, seq] = (frames, pcm, template)
                i += 1
    good = rows[0]
    bad = [
        {**good, "sequence": "no_audio", "audio": "audio/missing.wav"},       # skipped: missing_audio
        {**good, "sequence": "bad.name"},                                     # rejected: no usable name
        {**good, "intensity": "high", "sequence": "strong"},                  # skipped: unreadable intensity
        {**good, "sequence": "at_30", "fps": 30},                             # skipped: frame_rate
        {**good, "sequence": "cut_cache", "frames": "cut.pc2"},               # skipped: unreadable point cache
        dict(good),                                                           # rejected: duplicate row
    ]
    _write(f"{root}/cut.pc2", pc2_by_hand(expected[SUBJECTS[0], good["sequence"]][0])[:-7])
    table = f"{root}/LIST.csv"
    with open(table, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(good))
        w.writeheader()
        w.writerows(rows + bad)
    return {"table": table, "expected": expected}


def _tree(root: str) -> dict:
    return {os.path.relpath(os.path.join(d, n), root): hashlib.sha256(open(os.path.join(d, n), "rb").read()).hexdigest()
            for d, _, names in os.walk(root) for n in names}


@pytest.fixture(scope="module")
def mead(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("mead"))
    built = build_mead(root)
    before = _tree(root)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    code = data_main(["prepare", "--from", "table", built["table"], "-o", out, "--quiet", "--json"])
    assert code == 0
    assert _tree(root) == before  # inputs are never modified
    return root, built, out


def _normalised(v: np.ndarray, template: np.ndarray) -> np.ndarray:
    """FaceXHuBERT's per-axis recipe, computed here: (v − mean(T)) / (max(T) − min(T))."""
    return (v.astype(np.float64) - template.mean(0)) / (template.max(0) - template.min(0))


def test_every_row_is_prepared_or_reported_with_its_line(mead):
    _, built, out = mead
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["schema_version"] == 4 and m["corpus"] == "table"
    assert m["counts"] == {"input_sequences": 16, "written": 12, "skipped": 4}
    skipped = {s["key"]: (s["reason"], s["source"].split(":")[1].split(" ")[0]) for s in m["skipped"]}
    assert skipped == {"M003_S_no_audio": ("missing_audio", "14"), "M003_S_strong": ("unreadable", "16"),
                       "M003_S_at_30": ("frame_rate", "17"), "M003_S_cut_cache": ("unreadable", "18")}
    rejected = {(r["source"], r["reason"]) for r in m["rejected"]}
    assert rejected == {("LIST.csv:15", "unknown_name"), ("LIST.csv:19", "duplicate")}
    # the other files of the frames folders are counted, not lost: 4 folders, 2 of them read again by bad rows
    assert sum(r["count"] for r in m["ignored"]) == 6
    assert m["emotions"] == list(EMOTIONS) and m["intensities"] == list(INTENSITIES)
    assert m["default_split"] == "given"
    assert m["splits"]["given"]["val"] == ["M003_S_neutral_2_001", "W009_S_neutral_2_001"]
    assert m["splits"]["given"]["test"] == ["M003_S_happy_2_001", "W009_S_happy_2_001"]
    assert len(m["splits"]["given"]["train"]) == 8
    provenance = {i["path"] for i in m["provenance"]["inputs"]}
    assert "LIST.csv" in provenance and "LIST.csv:3: frames M003/angry_2_001/f7.ply" in provenance


def test_samples_hold_the_frames_audio_and_identity_of_their_row(mead):
    _, built, out = mead
    ds = PreparedDataset(out)
    assert len(ds) == 12
    for (subject, seq), (frames, pcm, template) in built["expected"].items():
        s = ds[f"{subject}_S_{seq}"]
        emotion, intensity, _ = seq.split("_")
        assert ds.emotions[s.emotion] == emotion and s.intensity == int(intensity)
        assert s.sentence == (1 if emotion == "neutral" else None) and s.meta.sequence == seq
        np.testing.assert_allclose(s.vertices, _normalised(frames, template), rtol=0, atol=2e-7)
        assert np.array_equal(s.audio, pcm.astype(np.float32) / 32768)
    meta_keys = set(ds[0].meta.to_json())
    assert {"intensity", "emotion", "sentence", "sequence"} <= meta_keys
    summary = summarise(ds.manifest)  # what inspect prints: samples per label and intensity
    rows = [seq.split("_")[:2] for _, seq in built["expected"]]
    assert summary["emotions"] == {label: sum(e == label for e, _ in rows) for label in ds.emotions}
    assert summary["intensities"] == {i: sum(n == i for _, n in rows) for i in sorted({n for _, n in rows})}


def test_the_dataset_validates_and_a_second_run_is_byte_identical(mead, tmp_path, capsys):
    root, built, out = mead
    assert data_main(["validate", out, "--quiet"]) == 0
    again = str(tmp_path / "again")
    assert data_main(["prepare", "--from", "table", built["table"], "-o", again, "--jobs", "2", "--quiet",
                      "--json"]) == 0
    shards = sorted(n for n in os.listdir(out) if n.startswith("shard-"))
    assert shards and all(open(os.path.join(out, n), "rb").read() == open(os.path.join(again, n), "rb").read()
                          for n in shards)
    capsys.readouterr()
    assert data_main(["prepare", "--from", "table", built["table"], "-o", again, "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["up_to_date"] is True


def test_a_table_without_its_columns_is_one_line(tmp_path, capsys):
    table = tmp_path / "LIST.csv"
    table.write_text("subject,sequence,frames,audio,fps,emotoin\n")
    assert data_main(["prepare", "--from", "table", str(table), "-o", str(tmp_path / "o"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "LIST.csv: missing column template; unknown column 'emotoin'" in err[0], err


def test_point_caches_read_back_what_was_written(tmp_path):
    frames = frames_around(small_face(3, 12)[0], 5)
    assert np.array_equal(read_point_cache(pc2_by_hand(frames), "a.pc2"), frames)
    assert np.array_equal(read_point_cache(mdd_by_hand(frames, 30), "a.mdd"), frames)
    with pytest.raises(InputError, match="header claims 5 frames of 12 points"):
        read_point_cache(mdd_by_hand(frames, 30)[:-1], "a.mdd")


def test_trains_and_predicts_with_an_emotion_and_an_intensity(mead, tmp_path, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fxh_cli.predict import main as predict_main
    from fxh_cli.train import main as train_main

    root, built, out = mead
    run = str(tmp_path / "run")
    assert train_main([out, "-o", run, "--encoder", "tiny", "--epochs", "1", "--lr", "1e-3", "--freeze", "conv",
                       "--quiet"]) == 0
    cfg = json.load(open(os.path.join(run, "config.json")))["model"]
    assert cfg["emotions"] == list(EMOTIONS) and cfg["intensities"] == list(INTENSITIES)
    wav = built["expected"][SUBJECTS[1], "happy_2_001"]
    speech = tmp_path / "speech.wav"
    speech.write_bytes(wav_bytes(np.tile(wav[1], 3), 16000))  # 3 × 9 frames of audio
    pred = str(tmp_path / "pred.npy")
    capsys.readouterr()
    assert predict_main([run, str(speech), "-o", pred, "--subject", "W009", "--emotion", "happy", "--intensity", "2",
                         "--json", "--device", "cpu"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["emotion"], r["intensity"], r["frames"]) == ("happy", 2, 27)
    assert np.load(pred).shape == (27, VERTICES, 3)
    angry = str(tmp_path / "angry.npy")
    assert predict_main([run, str(speech), "-o", angry, "--subject", "W009", "--emotion", "angry", "--intensity", "1",
                         "--quiet", "--device", "cpu"]) == 0
    assert not np.array_equal(np.load(angry), np.load(pred))  # the conditioning reaches the output
    for bad, needle in ((["--emotion", "sad"], "emotion 'sad' is not one the model was trained with"),
                        (["--emotion", "happy", "--intensity", "7"], "intensity 7 is not one")):
        capsys.readouterr()
        assert predict_main([run, str(speech), "-o", str(tmp_path / "x.npy"), *bad, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err


COLUMNS = ["subject", "sequence", "frames", "audio", "template", "fps", "emotion", "intensity"]


T, V = 4, 6  # frames of a sequence, vertices of its face (at FPS, above)


TEMPLATE, FACES = small_face(seed=5, n=V)


FRAMES = frames_around(TEMPLATE, T, seed=6).astype(np.float32)


RULE = "letters, digits, '_' and '-', starting with a letter or digit, at most 64"


def _files(root) -> None:
    """The files every row of these tables reads: one template, one wav, one .npy of frames."""
    (root / "T.obj").write_bytes(obj_bytes(TEMPLATE, FACES))
    (root / "a.wav").write_bytes(wav_bytes((noise_audio(T / FPS, 16000, seed=7) * 20000).astype(np.int16), 16000))
    np.save(root / "f.npy", FRAMES)


def _row(seq: str, **cells) -> list[str]:
    values = {"subject": "S1", "sequence": seq, "frames": "f.npy", "audio": "a.wav", "template": "T.obj",
              "fps": str(FPS), "emotion": "", "intensity": "", **cells}
    return [values[c] for c in COLUMNS]


def _table(root, rows: list[list[str]]) -> str:
    _files(root)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([COLUMNS, *rows])
    (root / "LIST.csv").write_text(buf.getvalue())
    return str(root / "LIST.csv")


def _prepare(table: str, out: str) -> dict:
    assert data_main(["prepare", "--from", "table", table, "-o", out, "--quiet", "--json"]) == 0
    return json.load(open(os.path.join(out, "manifest.json")))


def _skipped(m: dict) -> dict:
    return {s["sequence"]: (s["source"], s["reason"], s["message"]) for s in m["skipped"]}


# --- item 4: the table is parsed once --------------------------------------------------------
COUNT_OPENS = """
import sys
opened = []
sys.addaudithook(lambda event, args: opened.append(args[0]) if event == "open" and str(args[0]).endswith(
    "LIST.csv") else None)
from fxh_cli.data import main
code = main(["prepare", "--from", "table", sys.argv[1], "-o", sys.argv[2], "-j", "1", "--quiet"])
print("opens", len(opened))
sys.exit(code)
"""


def test_the_table_is_read_twice_per_run_whatever_its_rows(tmp_path):
    """Once parsed (its rate, its parts and every part's row come from that parse), once hashed
    for the provenance: not once more per row, which made a run quadratic in the rows."""
    table = _table(tmp_path, [_row(f"s{i:02d}") for i in range(40)])
    run = subprocess.run([sys.executable, "-c", COUNT_OPENS, table, str(tmp_path / "out")], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[-1] == "opens 2"
    m = json.load(open(tmp_path / "out" / "manifest.json"))
    assert m["counts"] == {"input_sequences": 40, "written": 40, "skipped": 0}


# --- item 10: cells, lines, escapes ----------------------------------------------------------
def test_a_cell_over_the_csv_field_limit_costs_its_row_only(tmp_path):
    huge = "x" * 200_000  # the csv module's field limit is 131,072 characters
    table = _table(tmp_path, [_row("ok1"), _row("big", audio=huge), _row("ok2")])
    m = _prepare(table, str(tmp_path / "out"))
    assert m["counts"] == {"input_sequences": 3, "written": 2, "skipped": 1}
    assert _skipped(m) == {"big": ("LIST.csv:3", "unreadable",
                                   "audio: a cell of 200000 characters, more than the 4096 a cell may have")}


def test_rows_are_named_by_the_file_line_they_start_on(tmp_path):
    table = _table(tmp_path, [_row("ok1"), _row("two_lines", emotion="an\ngry"), _row("late", intensity="high"),
                              _row("ok2")])
    assert open(table).read().count("\n") == 6  # the header, a record of two lines, three more
    m = _prepare(table, str(tmp_path / "out"))
    assert {k: v[0] for k, v in _skipped(m).items()} == {"two_lines": "LIST.csv:3", "late": "LIST.csv:5"}


def test_control_characters_in_messages_are_escaped_once(tmp_path, capsys):
    table = _table(tmp_path, [_row("ok1"), _row("two_lines", emotion="an\ngry"), _row("bad\x1b[2Jname")])
    m = _prepare(table, str(tmp_path / "out"))
    assert _skipped(m)["two_lines"][2] == (f"emotion 'an\\x0agry' is not usable ({RULE}) "
                                           "(the record runs from line 3 to line 4)")
    assert [r["message"] for r in m["rejected"]] == [f"sequence 'bad\\x1b[2Jname' is not usable ({RULE})"]


def test_a_nul_in_a_path_costs_its_row_only(tmp_path):
    table = _table(tmp_path, [_row("ok1"), _row("nul", frames="f\0.npy")])
    m = _prepare(table, str(tmp_path / "out"))
    assert _skipped(m) == {"nul": ("LIST.csv:3", "unreadable",
                                   "frames 'f\\x00.npy': a path cannot hold a NUL character")}


def test_a_quote_left_open_names_the_lines_it_took(tmp_path):
    _files(tmp_path)
    rows = ["subject,sequence,frames,audio,template,fps", "S1,ok1,f.npy,a.wav,T.obj,25", 'S1,"x,f.npy,a.wav,T.obj,25',
            "S1,ok2,f.npy,a.wav,T.obj,25"]
    (tmp_path / "LIST.csv").write_text("\n".join(rows) + "\n")
    m = _prepare(str(tmp_path / "LIST.csv"), str(tmp_path / "out"))
    assert [(r["source"], r["message"]) for r in m["rejected"]] == [
        ("LIST.csv:3", "sequence 'x,f.npy,a.wav,T.obj,25\\x0aS1,ok2,f.npy,a.wa'… is not usable "
         f"({RULE}) (the record runs from line 3 to line 4)")]


def _refused(tmp_path, capsys, data: bytes) -> str:
    (tmp_path / "LIST.csv").write_bytes(data)
    assert data_main(["prepare", "--from", "table", str(tmp_path / "LIST.csv"), "-o", str(tmp_path / "o"),
                      "--quiet"]) == 1
    return capsys.readouterr().out


def test_a_utf16_table_is_named_so(tmp_path, capsys):
    out = _refused(tmp_path, capsys, "subject,sequence,frames,audio,template,fps\n".encode("utf-16"))
    assert "  not used LIST.csv: unreadable: UTF-16 text; a table is read as UTF-8 (save it so)\n" in out


def test_a_header_of_many_columns_is_checked_in_linear_time(tmp_path, capsys):
    header = "subject,sequence,frames,audio,template,fps," + ",".join(f"c{i}" for i in range(100_000))
    out = _refused(tmp_path, capsys, (header + "\n").encode())
    assert "unknown column 'c0', 'c1', 'c2', 'c3', 'c4' and 99995 more (columns:" in out


# --- item 5: .npz frames ---------------------------------------------------------------------
def _zip(name: str, method: int, crc: int, size: int, stream: bytes) -> bytes:
    """A one-member zip written by hand: ``stream`` as the member's data, whatever ``size`` and
    ``crc`` its headers declare (zipfile would write the true ones)."""
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0x21, crc, len(stream), size,
                        len(name), 0) + name.encode()
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0x21, crc, len(stream), size,
                          len(name), 0, 0, 0, 0, 0, 0) + name.encode()
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central), len(local) + len(stream), 0)
    return local + stream + central + end


BOMB_MIB = 1100  # what the deflate bomb inflates to (MiB): more than the bound of a file read whole


LIAR_MIB = 512  # what the lying zip's stream inflates to (MiB), against the few bytes it declares


def _zeros_deflated(head: bytes, mib: int) -> tuple[bytes, int]:
    """A raw deflate stream of ``head`` and ``mib`` MiB of zeros, built from one compressed MiB
    (a full flush makes each MiB's output the same bytes), and its crc32."""
    zeros = bytes(1 << 20)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)
    block = c.compress(zeros) + c.flush(zlib.Z_FULL_FLUSH)
    crc = zlib.crc32(head)
    for _ in range(mib):
        crc = zlib.crc32(zeros, crc)
    return first + block * mib + c.flush(), crc


@functools.cache
def _bombs() -> dict[str, bytes]:
    """The .npz files of the issue (and a lying zip), each read by a row named after it."""
    claimed = npy_header(np.float32, (T, V, 3))
    head = npy_header(np.float32, ((BOMB_MIB << 20) // 4,))
    honest, honest_crc = _zeros_deflated(head, BOMB_MIB)
    lying, lying_crc = _zeros_deflated(claimed, LIAR_MIB)
    billion = io.BytesIO()
    with zipfile.ZipFile(billion, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("verts.npy", npy_header(np.float32, (10**9, V, 3)) + FRAMES.tobytes())
    return {"bomb": _zip("verts.npy", zipfile.ZIP_DEFLATED, honest_crc, len(head) + (BOMB_MIB << 20), honest),
            "liar": _zip("verts.npy", zipfile.ZIP_DEFLATED, lying_crc, len(claimed) + FRAMES.nbytes, lying),
            "billion": billion.getvalue(), "nozip": b"PK but not a zip at all"}


def _bomb_table(root) -> str:
    bombs = _bombs()
    for name, data in bombs.items():
        (root / f"{name}.npz").write_bytes(data)
    buf = io.BytesIO()
    np.savez_compressed(buf, verts=FRAMES.reshape(T, -1))
    (root / "good.npz").write_bytes(buf.getvalue())
    return _table(root, [_row(name, frames=f"{name}.npz") for name in [*bombs, "good"]])


NPZ_SKIPPED = {
    "bomb": ("LIST.csv:2: frames bomb.npz", "too_large",
             f"its array is {(BOMB_MIB << 20) + 128} bytes, more than the {MAX_MEMBER_BYTES} a file read whole "
             "may have"),
    "liar": ("LIST.csv:3: frames liar.npz", "unreadable",
             "not a readable .npz (BadZipFile: Bad CRC-32 for file 'verts.npy')"),
    "billion": ("LIST.csv:4: frames billion.npz", "unreadable",
                f"its .npy header claims (1000000000, {V}, 3) float32 ({10**9 * V * 3 * 4 + 128} bytes with the "
                f"header) but the zip says the array is {128 + FRAMES.nbytes} bytes"),
    "nozip": ("LIST.csv:5: frames nozip.npz", "unreadable",
              "not a readable .npz (BadZipFile: File is not a zip file)"),
}


def test_npz_bombs_cost_their_row_only(tmp_path):
    m = _prepare(_bomb_table(tmp_path), str(tmp_path / "out"))
    assert m["counts"] == {"input_sequences": 5, "written": 1, "skipped": 4}
    assert _skipped(m) == NPZ_SKIPPED
    assert [s["key"] for s in m["samples"]] == ["S1_S_good"]


PEAK_RSS = """
import sys
from fxh_cli.data import main
code = main(["prepare", "--from", "table", sys.argv[1], "-o", sys.argv[2], "-j", "1", "--quiet"])
""" + PRINT_PEAK_KIB + """
sys.exit(code)
"""


RSS_BOUND_MIB = 300


def test_npz_bombs_are_read_in_bounded_memory(tmp_path):
    """The whole prepare of the bombs' table, in one process (-j 1): its peak RSS."""
    run = subprocess.run([sys.executable, "-c", PEAK_RSS, _bomb_table(tmp_path), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    peak_mib = int(run.stdout.split()[-1]) / 1024
    print(f"peak RSS {peak_mib:.0f} MiB")
    assert peak_mib < RSS_BOUND_MIB


def _npz(arrays: dict, compressed: bool = True) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


GOOD_NPZ = _npz({"verts": FRAMES}, compressed=True)


def test_an_npz_member_is_its_npy_bytes():
    for data in (GOOD_NPZ, _npz({"verts": FRAMES}, compressed=False)):
        got = npz_member(data, "f.npz")
        assert bytes(got) == npy_header(np.float32, FRAMES.shape) + FRAMES.tobytes()
    two = _npz({"a": FRAMES, "b": FRAMES})
    try:
        npz_member(two, "two.npz")
    except InputError as exc:
        assert str(exc) == "two.npz: an .npz of 2 arrays, expected exactly one (T, V, 3)"
    else:
        raise AssertionError("two arrays were read")


@settings(max_examples=400, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.binary(max_size=200), st.sampled_from([GOOD_NPZ, _npz({"verts": FRAMES}, compressed=False)])
                 .flatmap(mutated)))
@example(_zip("v.npy", zipfile.ZIP_DEFLATED, 0, 1 << 29, b"\x03\x00"))
@example(_zip("v.npy", 12, 0, 10, bytes(10)))
def test_the_npz_reader_gives_an_npy_or_one_input_error(data):
    tracemalloc.start()
    try:
        got = npz_member(data, "f.npz")
    except InputError as exc:
        assert str(exc).startswith("f.npz: ") and "\n" not in str(exc) and exc.reason in ("unreadable", "too_large")
        return
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < 8 << 20
    _, dtype, shape, _, offset = read_npy_header(bytes(got[:1 << 16]))
    assert offset + int(np.prod(shape)) * dtype.itemsize == len(got)
