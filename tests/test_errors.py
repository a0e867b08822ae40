"""fxh_data/errors.py and cli/errors.py: one root for fxh's errors, one way every command ends. A
user error is one line with its exit status; a bug in fxh is its traceback, a line asking to report
it and EX_SOFTWARE (70), never a user-error line."""

import os
import subprocess
import sys

import pytest
import tomllib

from fxh_cli.errors import EX_SOFTWARE
from fxh_data import errors

BIN = os.path.dirname(sys.executable)
REPORT = "internal error: this is a bug in fxh; please report it, with the traceback above and the command that gave it"

# (the module whose function a command calls, that function, the console script's argv): each
# command's own code path, to where the injected bug raises
COMMANDS = {
    "fxh-train": ("fxh_model.training.trainer", "train", ["fxh-train", "DATASET", "-o", "RUN", "--encoder", "tiny"]),
    "fxh-predict": ("fxh_model.inference.predict", "check_request", ["fxh-predict", "RUN", "a.wav", "-o", "o.npy"]),
    "fxh-eval": ("fxh_data.dataset.reader", "PreparedDataset", ["fxh-eval", "RUN", "DATASET"]),
    "fxh-data validate": ("fxh_data.dataset.validate", "validate", ["fxh-data", "validate", "DATASET", "--quiet"]),
    "fxh-data synth": ("fxh_data.prepare.synth", "synth", ["fxh-data", "synth", "OUT"]),
    "fxh-data prepare": ("fxh_data.prepare.pipeline", "prepare", ["fxh-data", "prepare", "SRC", "-o", "OUT",
                                                                  "--quiet"]),
    "fxh-data inspect": ("fxh_data.dataset.manifest", "load_manifest", ["fxh-data", "inspect", "DATASET"]),
    "fxh-data export": ("fxh_data.exports.formats", "export", ["fxh-data", "export", "DATASET", "-o", "OUT"]),
    "fxh-data preview": ("fxh_data.exports.preview", "preview", ["fxh-data", "preview", "DATASET", "--key", "K",
                                                                 "-o", "OUT.mp4"]),
    "fxh-data decode": ("fxh_data.dataset.reader", "PreparedDataset", ["fxh-data", "decode", "DATASET", "--rig", "R",
                                                                      "-o", "OUT"]),
    "fxh-data fit": ("fxh_data.dataset.reader", "PreparedDataset", ["fxh-data", "fit", "DATASET", "--rig", "R",
                                                                   "-o", "OUT"]),
}
ENTRY = {"fxh-train": "fxh_cli.train", "fxh-predict": "fxh_cli.predict", "fxh-eval": "fxh_cli.evaluate",
         "fxh-data": "fxh_cli.data"}


def _with_bug(command: str, exc: str, cwd) -> subprocess.CompletedProcess:
    """Run ``command``'s main in a fresh interpreter whose library function raises ``exc``."""
    module, name, argv = COMMANDS[command]
    code = (f"import sys, importlib\nm = importlib.import_module({module!r})\n"
            f"def bug(*args, **kwargs):\n    raise {exc}\n"
            f"m.{name} = bug\nfrom {ENTRY[argv[0]]} import main\nsys.argv = {argv!r}\nsys.exit(main())\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=120)


@pytest.mark.parametrize("command, exc, last", [
    *((command, "KeyError('name')", "KeyError: 'name'") for command in COMMANDS),
    *((command, "ValueError('name')", "ValueError: name") for command in ("fxh-train", "fxh-data validate"))])
def test_a_bug_inside_a_command_shows_its_traceback_and_exit_70(command, exc, last, tmp_path):
    # before: fxh-train said "fxh-train: error: 'name'" and exit 2 for the KeyError, fxh-data
    # "fxh-data validate: error: name" and exit 2 for the ValueError, no traceback
    r = _with_bug(command, exc, tmp_path)
    assert r.returncode == EX_SOFTWARE == 70, r.stderr
    assert "Traceback (most recent call last):" in r.stderr
    assert f"\n{last}\n" in r.stderr
    assert r.stderr.endswith(f"\n{command}: {REPORT}\n")
    assert "error: name" not in r.stderr and "error: 'name'" not in r.stderr


def test_every_console_command_has_a_bug_injected():
    """Each console script of pyproject.toml, and each of fxh-data's subcommands, is in COMMANDS."""
    from fxh_cli.data import COMMANDS as DATA_COMMANDS

    with open(os.path.join(os.path.dirname(__file__), os.pardir, "pyproject.toml"), "rb") as f:
        scripts = tomllib.load(f)["project"]["scripts"]
    assert {c.split()[0] for c in COMMANDS} == set(scripts) == set(ENTRY)
    assert {script: f"{ENTRY[script]}:main" for script in scripts} == scripts
    assert sorted(c.split()[1] for c in COMMANDS if " " in c) == sorted(DATA_COMMANDS)


@pytest.mark.parametrize("command, exc, status", [
    *(("fxh-data validate", exc, status) for exc, status in [
        ("InputError('a.obj', 'truncated')", 2), ("UsageError('bad option')", 2), ("DatasetError('no manifest')", 2),
        ("ProcessLost('worker died')", 1)]),
    ("fxh-train", "UsageError('bad option')", 2), ("fxh-train", "ProcessLost('worker died')", 1)])
def test_an_fxh_error_inside_a_command_is_still_one_line(command, exc, status, tmp_path):
    r = _with_bug(command, f"__import__('fxh_data.errors').errors.{exc}", tmp_path)
    message = {"I": "a.obj: truncated", "U": "bad option", "D": "no manifest", "P": "worker died"}[exc[0]]
    assert (r.returncode, r.stderr) == (status, f"{command}: error: {message}\n")


def test_an_os_error_from_a_users_path_is_still_one_line(tmp_path):
    r = _with_bug("fxh-data validate", "PermissionError(13, 'Permission denied', 'DATASET/manifest.json')",
                  tmp_path)
    assert (r.returncode, r.stderr) == (1, "fxh-data validate: error: DATASET/manifest.json: Permission denied\n")


@pytest.mark.parametrize("argv, line", [
    (["fxh-data", "synth", "V", "--layout", "vocaset", "--subjects", "F1,F2"],
     "fxh-data synth: error: --layout vocaset takes a count of subjects, not 'F1,F2'"),
    (["fxh-data", "synth", "V", "--layout", "vocaset", "--subjects", "13"],
     "fxh-data synth: error: VOCASET has 12 subjects; asked for 13"),
    (["fxh-data", "synth", "V", "--layout", "table", "--subjects", "13"],
     "fxh-data synth: error: the table layout has up to 6 subjects; asked for 13"),
    (["fxh-predict", "m.pth", "a.wav", "-o", "o.npy"],
     "fxh-predict: error: a released .pth carries no templates: give --dataset PREPARED_DIR"),
    (["fxh-predict", "m.pth", "a.wav", "-o", "o.npy", "--checkpoint", "last"],
     "fxh-predict: error: --checkpoint last picks a checkpoint of a run directory; m.pth is a released .pth"),
])
def test_former_value_errors_are_still_one_line(argv, line, tmp_path):
    (tmp_path / "a.wav").touch()
    (tmp_path / "m.pth").touch()
    r = subprocess.run([os.path.join(BIN, argv[0]), *argv[1:]], capture_output=True, text=True, cwd=tmp_path,
                       env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=120)
    assert (r.returncode, r.stderr) == (2, line + "\n")


NAMES = ["InputError", "DatasetError", "UsageError", "DependencyError", "CheckpointError", "EncoderError",
         "TrainingDiverged", "ProcessLost"]


@pytest.mark.parametrize("name", NAMES)
def test_every_error_is_an_fxh_error(name):
    assert issubclass(getattr(errors, name), errors.FxhError)


def test_the_errors_module_defines_these_errors_and_no_other():
    """(Other modules may subclass FxhError, e.g. torchrun's RankFailed: only this module's own count.)"""
    own = [v.__name__ for v in vars(errors).values()
           if isinstance(v, type) and issubclass(v, BaseException) and v.__module__ == errors.__name__]
    assert sorted(own) == sorted(["FxhError", *NAMES])


def test_the_old_bases_and_homes_stay():
    """A library caller that caught ValueError (ImportError) still catches them; the model's
    modules hand out the same classes as before."""
    from fxh_model import checkpoint
    from fxh_model.network import encoder
    from fxh_model.training import distributed, trainer

    assert issubclass(errors.UsageError, ValueError) and issubclass(errors.DependencyError, ImportError)
    assert checkpoint.CheckpointError is errors.CheckpointError and encoder.EncoderError is errors.EncoderError
    assert trainer.TrainingDiverged is errors.TrainingDiverged and trainer.ProcessLost is errors.ProcessLost
    assert issubclass(distributed.RankFailed, errors.FxhError)
    assert (errors.FxhError.exit_status, errors.ProcessLost.exit_status) == (2, 1)


def test_the_errors_and_the_wrapper_import_without_torch():
    code = ("import sys\nsys.modules['torch'] = None\nimport fxh_data.errors, fxh_cli.errors\n"
            "assert fxh_data.errors.CheckpointError and fxh_cli.errors.run_command\n"
            "print(sorted(m for m in sys.modules if m.startswith(('torch.', 'fxh_model'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout, r.stderr) == (0, "[]\n", "")
