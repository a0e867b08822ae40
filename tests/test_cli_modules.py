"""The CLI is thin: one module per command that parses, calls the library and prints; and the
library's ``Predictor`` is exactly what ``fxh-predict`` runs."""

import ast
import importlib
import json
import os
import pathlib
import shutil

import numpy as np
import pytest

from fxh_cli import data

CLI = pathlib.Path(data.__file__).parent
DATA_COMMANDS = ("prepare", "validate", "inspect", "export", "preview", "synth", "decode", "fit")
MODEL_COMMANDS = {"fxh-train": "train", "fxh-predict": "predict", "fxh-eval": "evaluate"}
SHARED = ("errors", "options", "signals")  # what the command modules may import from one another
PARSER_BUILDERS = ("add_parser", "build_parser")
MAX_FUNCTION_LINES = 40
HEAVY = ("numpy", "torch", "soundfile", "trimesh", "transformers")


def modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text(), str(p)) for p in sorted(CLI.glob("*.py"))}


def functions(tree: ast.Module):
    return [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]


def test_every_command_is_a_module_with_its_parser_and_entry():
    for name in DATA_COMMANDS:
        module = importlib.import_module(f"fxh_cli.{name}")
        assert callable(module.add_parser) and callable(module.run), name
    for name in MODEL_COMMANDS.values():
        module = importlib.import_module(f"fxh_cli.{name}")
        assert callable(module.build_parser) and callable(module.main), name
    sub = next(a for a in data.build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert list(sub.choices) == list(DATA_COMMANDS) == list(data.COMMANDS)
    assert not (CLI / "model.py").exists()


def test_the_installed_commands_are_these_modules():
    tomllib = pytest.importorskip("tomllib")
    scripts = tomllib.loads((CLI.parent / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"fxh-data": "fxh_cli.data:main",
                       **{command: f"fxh_cli.{module}:main" for command, module in MODEL_COMMANDS.items()}}


def test_no_command_module_computes():
    """The modules parse, call and print: no numerical library is imported, no function but the
    parser builders is longer than MAX_FUNCTION_LINES lines, and the parser builders hold no
    control flow (they declare options); a command module imports only the shared ones."""
    for name, tree in modules().items():
        imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & set(HEAVY), (name, imported & set(HEAVY))
        for f in functions(tree):
            if f.name in PARSER_BUILDERS:
                flow = [type(n).__name__ for n in ast.walk(f) if isinstance(n, (ast.For, ast.While, ast.If, ast.Try))]
                assert flow == [] or (name == "data" and flow == ["For"]), (name, f.name, flow)
            else:
                assert f.end_lineno - f.lineno + 1 <= MAX_FUNCTION_LINES, (name, f.name)
        siblings = {n.module.split(".")[1] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                    and (n.module or "").startswith("fxh_cli.")}
        assert siblings <= set(SHARED), (name, siblings)


def test_no_command_module_imports_private_library_names():
    for name, tree in modules().items():
        private = [(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                   and (n.module or "").startswith(("fxh_data", "fxh_model")) for a in n.names
                   if a.name.startswith("_") and not a.name.startswith("__")]  # __version__ is public
        assert private == [], name


def test_export_sequence_is_what_the_command_writes(prepared, tmp_path, capsys):
    from dataclasses import asdict

    from fxh_data.exports.formats import export_sequence

    assert data.main(["export", prepared, "--format", "mdd", "--key", "F1_41", "-o", str(tmp_path / "cli"),
                      "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    written = export_sequence(prepared, "mdd", str(tmp_path / "lib"), key="F1_41")
    assert asdict(written) == {**said, "cache": str(tmp_path / "lib.mdd"), "rest_mesh": str(tmp_path / "lib.obj")}
    for ext in ("mdd", "obj"):
        assert (tmp_path / f"cli.{ext}").read_bytes() == (tmp_path / f"lib.{ext}").read_bytes()
    with pytest.raises(ValueError, match="exactly one of --key"):
        export_sequence(prepared, "pc2", str(tmp_path / "x"), key="F1_41", npy=str(tmp_path / "cli.mdd"))
    with pytest.raises(ValueError, match="unknown sequence format 'faceformer'"):
        export_sequence(prepared, "faceformer", str(tmp_path / "x"), key="F1_41")


def test_preview_audio_is_the_recording_cut_or_padded_to_the_frames(prepared, tmp_path):
    from kit import noise_audio, wav_bytes

    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.exports.preview import recording

    s = PreparedDataset(prepared)["F1_41"]
    frames = len(s.vertices)
    assert np.array_equal(recording(None, s, frames, 25), s.audio)  # the sample's own span: frames · 640 samples
    longer = recording(None, s, frames + 2, 25)
    assert len(longer) == (frames + 2) * 640 and np.array_equal(longer[:len(s.audio)], s.audio)
    assert not longer[len(s.audio):].any()
    pcm = (noise_audio(0.1, 16000) * 20000).astype(np.int16)
    (tmp_path / "a.wav").write_bytes(wav_bytes(pcm, 16000))
    cut = recording(str(tmp_path / "a.wav"), s, 1, 25)  # 16 kHz in: the samples as they are, 640 of them
    assert np.array_equal(cut, pcm[:640] / np.float32(32768))
    assert recording(None, None, frames, 25) is None
    with pytest.raises(ValueError, match="no such recording"):
        recording(str(tmp_path / "none.wav"), s, frames, 25)


# --- Predictor: what fxh-predict runs --------------------------------------------------------------
torch_needed = pytest.mark.skipif(importlib.util.find_spec("torch") is None
                                  or importlib.util.find_spec("transformers") is None,
                                  reason="needs the model extra")
TINY = dict(encoder="tiny", lr=1e-3, freeze="all", gru_hidden=16, progress=False)


SHIFT = 0.01  # normalised units: what epoch 2 adds to every output coordinate (the output layer's bias)


@pytest.fixture(scope="module")
def two_epochs(prepared, tmp_path_factory):
    """A run of one epoch, then a checkpoint of "epoch 2" that only last.json names: epoch 1's
    weights with SHIFT added to the output layer's bias, so that its every vertex coordinate is
    epoch 1's + SHIFT · the subject's scale in raw units. Returns the run and epoch 1's folder."""
    from fxh_model.checkpoint import CHECKPOINTS, LAST, load_checkpoint, read_pointer, save_checkpoint
    from fxh_model.training.trainer import TrainOptions, train

    run = str(tmp_path_factory.mktemp("two") / "run")
    train(prepared, run, TrainOptions(epochs=1, **TINY))
    weights = load_checkpoint(run)[0]
    save_checkpoint(run, {**weights, "fc.bias": weights["fc.bias"] + SHIFT}, {}, {"epoch": 2}, (LAST,))
    assert (read_pointer(run, "best")["epoch"], read_pointer(run, "last")["epoch"]) == (1, 2)
    return run, os.path.join(run, CHECKPOINTS, read_pointer(run, "best")["folder"])


@pytest.fixture(scope="module")
def speech(tmp_path_factory) -> str:
    from kit import noise_audio, wav_bytes

    path = tmp_path_factory.mktemp("speech") / "speech.wav"
    path.write_bytes(wav_bytes(noise_audio(0.5, 22050), 22050))  # 12 frames at 25 fps, resampled to 16 kHz
    return str(path)


@torch_needed
def test_predictor_writes_what_fxh_predict_writes_and_says_so(two_epochs, prepared, speech, tmp_path, capsys):
    from fxh_cli.predict import main as predict_main
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_model.inference.predict import Predictor

    run, _ = two_epochs
    for pointer, epoch in (("best", 1), ("last", 2)):
        cli, lib = str(tmp_path / f"cli-{pointer}.npy"), str(tmp_path / f"lib-{pointer}.npy")
        args = ["--subject", "M4", "--condition", "F3", "--emotion", "expressive"]
        assert predict_main([run, speech, "-o", cli, "--checkpoint", pointer, "--json", *args]) == 0
        said = json.loads(capsys.readouterr().out)
        predictor = Predictor.from_checkpoint(run, pointer, device="cpu")
        r = predictor.predict(speech, lib, subject="M4", condition="F3", emotion="expressive")
        assert r == {**said, "npy": lib}
        a, b = np.load(cli), np.load(lib)
        assert a.shape == (12, 23370, 3) and a.dtype == np.float32 and np.array_equal(a, b)
        c = predictor.checkpoint
        assert (c.which, c.epoch, c.released, c.pointers) == (pointer, epoch, False, (pointer,))
        assert r["weights"] == {"path": c.path, "released": False, "epoch": epoch}
        assert os.path.basename(os.path.dirname(c.path)).startswith(f"epoch-{epoch:04d}-")
    best, last = np.load(tmp_path / "lib-best.npy"), np.load(tmp_path / "lib-last.npy")
    scale = PreparedDataset(prepared).stats("M4").scale  # raw = normalised · scale + mean, per axis
    assert np.abs(last - best - SHIFT * scale).max() < 1e-3 and np.abs(SHIFT * scale).min() > 0.1  # mm


@torch_needed
def test_predictor_picks_best_by_default_or_a_checkpoint_folder_named(two_epochs, prepared, speech, tmp_path):
    from fxh_model.checkpoint import CheckpointError
    from fxh_model.inference.predict import Predictor

    run, first = two_epochs
    default = Predictor.from_checkpoint(run, device="cpu")
    named = Predictor.from_checkpoint(run, first, device="cpu")
    folder = Predictor.from_checkpoint(first, device="cpu")  # the folder itself, as fxh-predict takes it
    assert (default.checkpoint.which, default.checkpoint.epoch) == ("best", 1)
    assert (named.checkpoint.which, named.checkpoint.pointers, named.checkpoint.epoch) == (None, ("best",), 1)
    assert default.checkpoint.path == named.checkpoint.path == folder.checkpoint.path
    assert (default.subjects, default.emotions, default.intensities) == (["F1", "F3", "M4"],
                                                                         ["neutral", "expressive"], [])
    r = default.predict(speech, str(tmp_path / "d.npy"))  # defaults: F1's template and style, neutral
    assert (r["subject"], r["condition"], r["emotion"], r["intensity"]) == ("F1", "F1", "neutral", None)
    with_dataset = Predictor.from_checkpoint(run, first, device="cpu", dataset=prepared)
    with_dataset.predict(speech, str(tmp_path / "w.npy"))
    # the dataset's templates and statistics are the ones the run copied from it
    assert np.array_equal(np.load(tmp_path / "w.npy"), np.load(tmp_path / "d.npy"))
    other = str(tmp_path / "other")
    shutil.copytree(run, other)
    with pytest.raises(CheckpointError, match="not a checkpoint of the run"):
        Predictor.from_checkpoint(other, first, device="cpu")
    with pytest.raises(ValueError, match="--emotion/--intensity: emotion 'happy'"):
        default.predict(speech, str(tmp_path / "x.npy"), emotion="happy")
    assert not (tmp_path / "x.npy").exists()
