"""The built wheel in a fresh virtual environment without extras, as `pip install fxh` leaves a
user: each command that needs an extra says which, in one line. Slow (builds and installs):
deselect with -m 'not slow'."""

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fxh_data.assets import SPEECH_WAV
from fxh_data.dataset.reader import PreparedDataset

pytestmark = pytest.mark.slow

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOT_SOURCE = shutil.ignore_patterns(".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
                                    ".hypothesis", "demo", "bench-out")
TORCH_HINT = " (torch's CPU-only build, without CUDA: first pip install torch --index-url https://download.pytorch.org/whl/cpu)"


def quiet_run(args: list[str]) -> None:
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, (args, r.stdout[-2000:], r.stderr[-2000:])


@pytest.fixture(scope="module")
def bare_bin(tmp_path_factory) -> str:
    """The bin/ folder of a fresh venv holding the wheel built from this tree and its base
    dependencies only (from the package registry). Built from a copy, so that no build/ folder
    of an earlier build can leak into the wheel."""
    root = tmp_path_factory.mktemp("install")
    src, dist, venv = root / "src", root / "dist", root / "venv"
    shutil.copytree(REPO, src, ignore=NOT_SOURCE)
    quiet_run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(src), "-w", str(dist)])
    (wheel,) = os.listdir(dist)
    quiet_run([sys.executable, "-m", "venv", str(venv)])
    quiet_run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
               str(dist / wheel)])
    r = subprocess.run([str(venv / "bin" / "python"), "-c", "import importlib.util as u; print([m for m in ("
                        "'torch', 'transformers', 'OpenEXR', 'pyrender', 'numba', 'matplotlib') if u.find_spec(m)])"],
                       capture_output=True, text=True)
    assert r.stdout.strip() == "[]", r.stdout  # no extra came along
    return str(venv / "bin")


def one_error_line(bare_bin: str, command: list[str], cwd: str) -> str:
    r = subprocess.run([os.path.join(bare_bin, command[0]), *command[1:]], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr, (command, r.stderr)
    *progress, line = r.stderr.splitlines()  # progress lines (a log's: stderr is a pipe) before the error
    assert all(re.match(r"[\w ]+: +\d+%\|", p) for p in progress), (command, r.stderr)
    return line


def test_each_command_names_the_extra_it_needs(bare_bin, prepared, tmp_path):
    cases = {
        ("fxh-data", "export", prepared, "--format", "exr", "--key", "F1_41", "-o", "vat.exr"):
            "fxh-data export: error: needs OpenEXR, which is not installed: pip install 'fxh[exr]'",
        ("fxh-data", "preview", prepared, "--key", "F1_41", "-o", "F1_41.mp4"):
            "fxh-data preview: error: needs imageio_ffmpeg, which is not installed: pip install 'fxh[preview]'",
        ("fxh-train", prepared, "-o", "run", "--encoder", "tiny"):
            "fxh-train: error: needs torch, which is not installed: pip install 'fxh[model]'" + TORCH_HINT,
        ("fxh-predict", "run", SPEECH_WAV, "-o", "speech.npy"):
            "fxh-predict: error: needs torch, which is not installed: pip install 'fxh[model]'" + TORCH_HINT,
        ("fxh-eval", "run", prepared):
            "fxh-eval: error: needs torch, which is not installed: pip install 'fxh[model]'" + TORCH_HINT,
    }
    for command, line in cases.items():
        assert one_error_line(bare_bin, list(command), str(tmp_path)) == line
    assert sorted(os.listdir(tmp_path)) == []  # nothing written on the way


def test_eval_of_predictions_names_the_eval_extra_for_the_surface_metric(bare_bin, prepared, tmp_path):
    """fxh-eval --predictions needs no torch: without numba only its surface metric stops, and
    says how to get it or skip it; with --no-surface the rest runs."""
    ds = PreparedDataset(prepared)
    predictions = tmp_path / "pred"
    predictions.mkdir()
    for key in ds.split("test"):
        s = ds[key]
        np.save(predictions / f"{key}.npy", ds.to_raw(s.subject, s.vertices, s.framestats).astype(np.float32))
    line = one_error_line(bare_bin, ["fxh-eval", "--predictions", str(predictions), prepared, "--units", "raw"],
                          str(tmp_path))
    assert line.startswith("fxh-eval: error: ") and "numba" in line and "pip install 'fxh[eval]'" in line \
        and "--no-surface" in line, line
    r = subprocess.run([os.path.join(bare_bin, "fxh-eval"), "--predictions", str(predictions), prepared, "--units",
                        "raw", "--no-surface", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert '"sequences": 6' in r.stdout


def test_help_version_and_the_data_side_work_without_extras(bare_bin, prepared, tmp_path):
    for command in ("fxh-data", "fxh-train", "fxh-predict", "fxh-eval"):
        for flag in ("--help", "--version"):
            r = subprocess.run([os.path.join(bare_bin, command), flag], capture_output=True, text=True)
            assert r.returncode == 0 and r.stdout and r.stderr == "", (command, flag, r.stderr)
    r = subprocess.run([os.path.join(bare_bin, "fxh-data"), "validate", prepared, "--quiet"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout.startswith("OK "), r.stderr
    r = subprocess.run([os.path.join(bare_bin, "fxh-data"), "export", prepared, "--format", "pc2", "--key", "F1_41",
                        "-o", str(tmp_path / "F1_41.pc2")], capture_output=True, text=True)
    assert r.returncode == 0 and os.path.isfile(tmp_path / "F1_41.pc2"), r.stderr
