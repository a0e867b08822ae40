import fcntl
import hashlib
import json
import os
import re
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest
from conftest import corpus_archives
from kit import (
    cli,
    one_line,
)

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.progress import LOG_INTERVAL_S

BIN = os.path.dirname(sys.executable)


def test_user_error_is_one_line_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fxh_cli.data", "prepare", str(tmp_path / "nope.tgz"),
                        "-o", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "nope.tgz: no such file or folder" in r.stderr
    assert "Traceback" not in r.stderr


def test_inspect_json_and_text(prepared, capsys):
    assert main(["inspect", prepared, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["synthetic"] is True
    assert sum(v["samples"] for v in s["subjects"].values()) == s["total"]["samples"] == s["counts"]["written"]
    assert s["skipped_by_reason"] == {"missing_scan": 2}
    assert main(["inspect", prepared]) == 0
    out = capsys.readouterr().out
    assert out.startswith("SYNTHETIC ") and "splits faceXhubert (default)" in out


def test_end_to_end_console_scripts(tmp_path):
    """The installed entry point: synth → prepare → validate, as the README runs it."""
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-data")
    corpus, out = str(tmp_path / "c"), str(tmp_path / "d")
    r = subprocess.run([exe, "synth", corpus, "--subjects", "F2", "--sentences", "1,41", "--seconds", "0.2", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("SYNTHETIC")
    archives = sorted(os.path.join(corpus, n) for n in os.listdir(corpus) if n.endswith(".tgz"))
    r = subprocess.run([exe, "prepare", *archives, "-o", out, "--jobs", "2", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0 and "2 of 2 sequences written" in r.stdout, r.stderr
    r = subprocess.run([exe, "validate", out, "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("OK")


def test_every_command_has_a_version_and_python_m_fxh_data_works():
    from fxh_data import __version__

    exe = os.path.dirname(sys.executable)
    for cmd in (["fxh-data"], ["fxh-data", "prepare"], ["fxh-train"], ["fxh-predict"], ["fxh-eval"]):
        r = subprocess.run([os.path.join(exe, cmd[0]), *cmd[1:], "--version"], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.strip().endswith(f"(fxh) {__version__}"), (cmd, r.stderr)
    r = subprocess.run([sys.executable, "-m", "fxh_data", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"fxh-data (fxh) {__version__}"


# --- --json: one JSON object on stdout naming what was written ---------------------------------
def one_json(capsys) -> dict:
    captured = capsys.readouterr()
    assert captured.err == ""  # no progress bars with --json
    return json.loads(captured.out)


def test_synth_json_names_its_archives(tmp_path, capsys):
    out = str(tmp_path / "corpus")
    assert main(["synth", out, "--subjects", "F2", "--sentences", "1,41", "--seconds", "0.2", "--json"]) == 0
    r = one_json(capsys)
    on_disk = sorted(n for n in os.listdir(out) if n.endswith(".tgz"))
    assert r["out"] == out and sorted(r["archives"]) == on_disk == ["faces01.tgz", "rest.tgz"]
    assert r["sequences"] == 2 and r["missing_scans"] == [] and r["synthetic"] is True
    assert r["bytes"] == sum(os.path.getsize(os.path.join(out, n)) for n in on_disk)


def test_export_json_for_every_format(prepared, tmp_path, capsys):
    ds = PreparedDataset(prepared)
    frames = len(ds["F1_41"].vertices)
    layout = str(tmp_path / "ff")
    assert main(["export", prepared, "-o", layout, "--json"]) == 0
    r = one_json(capsys)
    expected = {"format": "faceformer", "sequences": len(ds.keys()), "subjects": 3, "naming": "faceXhubert",
                "out": layout, "fps": 25}
    assert {k: r.get(k) for k in expected} == expected
    assert len(os.listdir(os.path.join(layout, "wav"))) == len(ds.keys())

    assert main(["export", prepared, "--format", "pc2", "--key", "F1_41", "-o", str(tmp_path / "F1_41"), "--json"]) == 0
    r = one_json(capsys)
    expected = {"format": "pc2", "cache": str(tmp_path / "F1_41.pc2"), "rest_mesh": str(tmp_path / "F1_41.obj"),
                "frames": frames, "fps": 25, "points": 23370}
    assert {k: r.get(k) for k in expected} == expected and os.path.isfile(r["rest_mesh"])
    assert os.path.getsize(r["cache"]) == 32 + frames * 23370 * 12  # PC2: 32-byte header, float32 xyz

    folder = str(tmp_path / "frames")
    assert main(["export", prepared, "--format", "obj", "--key", "F1_41", "-o", folder, "--json"]) == 0
    r = one_json(capsys)
    assert r["format"] == "obj" and r["folder"] == folder and r["frames"] == frames
    assert [os.path.basename(p) for p in r["files"]] == [f"frame_{i:05d}.obj" for i in range(1, frames + 1)]
    assert all(os.path.isfile(p) for p in r["files"])

    pytest.importorskip("OpenEXR")
    vat = str(tmp_path / "vat.exr")
    assert main(["export", prepared, "--format", "exr", "--key", "F1_41", "-o", vat, "--json"]) == 0
    r = one_json(capsys)
    assert (r["format"], r["frames"], r["vertices"]) == ("exr", frames, 23370)
    assert [os.path.basename(r[k]) for k in ("texture", "sidecar", "mesh")] == ["vat.exr", "vat.json", "vat.glb"]
    assert all(os.path.isfile(r[k]) for k in ("texture", "sidecar", "mesh"))


def test_json_errors_are_one_line_on_stderr_and_nothing_on_stdout(prepared, tmp_path, capsys):
    assert main(["export", prepared, "--format", "pc2", "--key", "F9_99", "-o", str(tmp_path / "x"), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"fxh-data export: error: no sample 'F9_99' in {prepared}\n"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["synth", str(foreign), "--subjects", "F2", "--sentences", "1", "--json"]) != 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and str(foreign) in captured.err
    assert os.listdir(foreign) == ["notes.txt"]


# --- progress: a live bar on a terminal, lines in a log ---------------------------------------
def synth_command(out) -> list[str]:
    return [os.path.join(BIN, "fxh-data"), "synth", str(out), "--subjects", "F2", "--sentences", "1,2,41", "--seconds",
            "0.2"]


def test_progress_is_a_live_bar_on_a_terminal(tmp_path):
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal 100 columns wide
    proc = subprocess.Popen(synth_command(tmp_path / "c"), stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    shown = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the terminal's other end closed
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    assert proc.wait() == 0
    frames = shown.decode().split("\r")
    # redrawn in place, one frame over the last (at most one every LIVE_INTERVAL_S), from 0/3 to 3/3;
    # then the line ends (the terminal writes "\n" as "\r\n")
    done = [int(re.search(r"(\d)/3 \[", f).group(1)) for f in frames[:-1] if f]
    assert done[0] == 0 and done[-1] == 3 and len(done) >= 3 and done == sorted(done), frames
    assert frames[0] == "" and frames[-1] == "\n"


def test_progress_in_a_log_is_lines_without_carriage_returns(tmp_path):
    with open(tmp_path / "log", "wb") as log:
        r = subprocess.run(synth_command(tmp_path / "c"), stdout=subprocess.PIPE, stderr=log)
    assert r.returncode == 0
    text = (tmp_path / "log").read_text()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 2 and text.endswith("\n")  # the first and the last: it took under LOG_INTERVAL_S
    assert lines[0].startswith("synth:   0%|          | 0/3 [") and lines[1].startswith("synth: 100%|##########| 3/3 [")


# --- the model's commands ---------------------------------------------------------------------
# fast: a frozen tiny encoder, a 16-unit GRU, the codetalker preset's 4 training sequences (F3 e01, M4 e01–e03)
TINY_TRAIN = ["--encoder", "tiny", "--freeze", "all", "--gru-hidden", "16", "--lr", "1e-3", "--preset", "codetalker"]


def test_train_log_is_a_line_per_interval_without_carriage_returns(prepared, tmp_path):
    """fxh-train with stderr to a file (a log): one line at the start, one every LOG_INTERVAL_S
    at most, and the last with the final epoch and loss; no redrawn frames."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    run = str(tmp_path / "run")
    start = time.monotonic()
    with open(tmp_path / "log", "wb") as log:
        r = subprocess.run([os.path.join(BIN, "fxh-train"), prepared, "-o", run, *TINY_TRAIN, "--epochs", "2"],
                           stdout=subprocess.PIPE, stderr=log, text=True)
    elapsed = time.monotonic() - start
    assert r.returncode == 0 and r.stdout.startswith(f"trained {run}: 2 epochs on 4 sequences")
    text = (tmp_path / "log").read_text()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert 2 <= len(lines) <= 2 + elapsed // LOG_INTERVAL_S, lines
    assert all(line.startswith("train: ") for line in lines), lines
    assert lines[0].startswith("train:   0%|          | 0/8 [")
    assert re.fullmatch(r"train: 100%\|##########\| 8/8 \[.*, epoch=2, loss=[0-9.e+-]+\]", lines[-1]), lines[-1]
    last_loss = json.loads(open(os.path.join(run, "metrics.jsonl")).read().splitlines()[-1])["train_loss"]
    assert lines[-1].endswith(f"loss={last_loss:.3g}]")


def test_train_and_predict_json(prepared, tmp_path, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fxh_cli.predict import main as predict_main
    from fxh_cli.train import main as train_main
    from fxh_data.assets import SPEECH_WAV

    run = str(tmp_path / "run")
    assert train_main([prepared, "-o", run, *TINY_TRAIN, "--epochs", "1", "--json"]) == 0
    r = one_json(capsys)
    rows = [json.loads(line) for line in open(os.path.join(run, "metrics.jsonl"))]
    assert (r["run"], r["epochs"], r["train"], r["subjects"]) == (run, 1, 4, ["F3", "M4"])
    assert r["metrics"] == rows and len(rows) == 1
    folder = r["checkpoints"]["last"]["folder"]
    assert r["checkpoints"] == {"best": {"folder": folder, "epoch": 1}, "last": {"folder": folder, "epoch": 1}}
    assert sorted(os.listdir(folder)) == ["optim.safetensors", "state.json", "weights.safetensors"]

    out = str(tmp_path / "speech.npy")
    assert predict_main([run, SPEECH_WAV, "-o", out, "--subject", "F3", "--json"]) == 0
    p = one_json(capsys)
    assert np.load(out, mmap_mode="r").shape == (288, 23370, 3)  # 11.52 s at 25 fps
    expected = {"npy": out, "frames": 288, "fps": 25, "subject": "F3", "condition": "F3", "emotion": "neutral",
                "alignment": "fxh"}
    assert {k: p[k] for k in expected} == expected
    assert p["weights"] == {"path": os.path.join(folder, "weights.safetensors"), "released": False, "epoch": 1}
    assert p["audio"]["sample_rate"] == 44100 and p["seconds"] == 11.52

    assert predict_main([run, SPEECH_WAV, "-o", out, "--json"]) == 2  # exists, no --force
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith("fxh-predict: error: ") and captured.err.count("\n") == 1


# --- inputs are never modified ------------------------------------------------------------------
def _tree_hashes(folder):
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            p = os.path.join(root, name)
            out[os.path.relpath(p, folder)] = (hashlib.sha256(open(p, "rb").read()).hexdigest(), os.stat(p).st_mtime_ns)
    return out


@pytest.mark.slow
def test_no_command_modifies_its_inputs(tiny_corpus, prepared, tmp_path):
    from fxh_cli.data import main

    before_corpus, before_ds = _tree_hashes(tiny_corpus), _tree_hashes(prepared)
    assert main(["prepare", *corpus_archives(tiny_corpus), "-o", str(tmp_path / "again"), "--quiet"]) == 0
    assert main(["validate", prepared, "--quiet"]) == 0
    assert main(["inspect", prepared, "--json"]) == 0
    try:
        import transformers  # noqa: F401
    except ImportError:
        transformers = None
    if transformers is not None:
        from fxh_cli.evaluate import main as eval_main
        from fxh_cli.predict import main as predict_main
        from fxh_cli.train import main as train_main
        from fxh_data.assets import SPEECH_WAV

        speech_before = _tree_hashes(os.path.dirname(SPEECH_WAV))
        assert train_main([prepared, "-o", str(tmp_path / "run"), "--encoder", "tiny", "--epochs", "1", "--quiet"]) == 0
        assert eval_main([str(tmp_path / "run"), prepared, "--split", "test", "--no-surface", "--json"]) == 0
        assert predict_main([str(tmp_path / "run"), SPEECH_WAV, "-o", str(tmp_path / "p.npy")]) == 0
        assert _tree_hashes(os.path.dirname(SPEECH_WAV)) == speech_before
    assert _tree_hashes(tiny_corpus) == before_corpus
    assert _tree_hashes(prepared) == before_ds


@pytest.mark.parametrize("args", [
    ["prepare", "SRC", "-o", "OUT", "--shard-mb", "inf"], ["prepare", "SRC", "-o", "OUT", "--shard-mb", "0"],
    ["prepare", "SRC", "-o", "OUT", "--tolerance", "nan"], ["prepare", "SRC", "-o", "OUT", "--tolerance", "-1"],
    ["prepare", "SRC", "-o", "OUT", "--jobs", "0"], ["prepare", "SRC", "-o", "OUT", "--fps", "0"],
    ["prepare", "SRC", "-o", "OUT", "--fps", "-25"], ["prepare", "SRC", "-o", "OUT", "--source-fps", "0"],
    ["synth", "OUT", "--seconds", "-1"], ["synth", "OUT", "--subjects", "F9"], ["synth", "OUT", "--subjects", "0"],
    ["synth", "OUT", "--sentences", "0-3"], ["synth", "OUT", "--sentences", "x"],
    ["validate", "SRC", "--jobs", "-2"], ["preview", "SRC", "--key", "F1_01", "-o", "OUT", "--size", "0"],
    ["prepare", "SRC", "-o", "OUT", "--jobs", "99999999999999999999"], ["synth", "OUT", "--seconds", "1e20"],
    ["preview", "SRC", "--key", "F1_01", "-o", "OUT", "--size", "99999"]])
def test_numeric_options_are_checked_before_anything_is_written(args, tiny_corpus, tmp_path):
    out = str(tmp_path / "out")
    args = [out if a == "OUT" else tiny_corpus if a == "SRC" else a for a in args]
    r = cli(*args)
    assert r.returncode == 2 and "error: argument" in one_line(r.stderr)
    assert not os.path.exists(out)
