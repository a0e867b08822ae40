"""The table corpus against hostile tables and frames files: the table is parsed once per run
(not once per row), a bad cell or record costs its row only and is named by its file line,
messages escape once, and an ``.npz`` is read with the bounds of an ``.npy`` (a deflate bomb, a
header claiming 10⁹ frames or a file that is no zip costs its row, in bounded memory)."""

import csv
import io
import json
import os
import subprocess
import sys

import numpy as np
from kit import frames_around, noise_audio, obj_bytes, small_face, wav_bytes

from fxh_cli.data import main as data_main

COLUMNS = ["subject", "sequence", "frames", "audio", "template", "fps", "emotion", "intensity"]
T, V, FPS = 4, 6, 25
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
    assert _skipped(m)["two_lines"][2] == f"emotion 'an\\x0agry' is not usable ({RULE})"
    assert [r["message"] for r in m["rejected"]] == [f"sequence 'bad\\x1b[2Jname' is not usable ({RULE})"]
