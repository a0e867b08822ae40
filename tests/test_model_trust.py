"""Trust under hostile conditions (model side): fxh-train writes only into its own run folders,
keeps every checkpoint whole through a kill at any instant and refuses one whose files disagree,
trains only on a dataset that passes validate's structural checks, stops on a non-finite loss and
on a signal in one line; fxh-eval and fxh-predict refuse data unlike the training data, and
fxh-predict never writes over its recording, a folder or a file it did not write, nor leaves a
partial file. Every situation is built here."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
safetensors_torch = pytest.importorskip("safetensors.torch")

from conftest import corpus_archives  # noqa: E402
from kit import noise_audio, one_line, tree, wait_for, wav_bytes, write_vocaset  # noqa: E402
from model_kit import TINY_ARGS  # noqa: E402

from fxh_cli.evaluate import main as eval_main  # noqa: E402
from fxh_cli.predict import main as predict_main  # noqa: E402
from fxh_cli.signals import Interrupted  # noqa: E402
from fxh_cli.train import main as train_main  # noqa: E402
from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402
from fxh_model.checkpoint import CHECKPOINTS, OPTIM, STATE, WEIGHTS, load_checkpoint, load_weights, read_pointer  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402

# Fast settings: a frozen tiny encoder, a 16-unit GRU, the codetalker preset's 4 training sequences.
TINY = dict(encoder="tiny", lr=1e-3, freeze="all", gru_hidden=16, preset="codetalker", progress=False)
FXH_TRAIN = os.path.join(os.path.dirname(sys.executable), "fxh-train")


def same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def reference(prepared, tmp_path_factory):
    """The last weights of an uninterrupted 2-epoch run."""
    run = str(tmp_path_factory.mktemp("reference") / "run")
    train(prepared, run, TrainOptions(epochs=2, **TINY))
    return load_checkpoint(run)[0]


@pytest.fixture(scope="module")
def small_run(prepared, tmp_path_factory):
    run = str(tmp_path_factory.mktemp("small") / "run")
    train(prepared, run, TrainOptions(epochs=1, **TINY))
    return run


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "speech.wav"
    path.write_bytes(wav_bytes(noise_audio(0.5, 16000), 16000))
    return str(path)


# --- the run folder ---------------------------------------------------------------------------------
def test_train_writes_only_into_a_new_or_empty_folder_or_its_own_run(prepared, tmp_path, capsys):
    theirs = tmp_path / "theirs"
    (theirs / CHECKPOINTS).mkdir(parents=True)
    (theirs / "config.json").write_text('{"mine": true}')
    (theirs / CHECKPOINTS / "last.json").write_text('{"mine": true}')  # a file's bare presence makes no run
    (theirs / "notes.txt").write_text("mine")
    before = tree(str(theirs)), tree(prepared)
    for out, extra, why in ((prepared, [], "an fxh dataset folder, not a run folder"),
                            (str(theirs), [], "not an fxh run folder"),
                            (str(theirs), ["--resume"], "not an fxh run folder")):
        assert train_main([prepared, "-o", out, "--epochs", "1", *TINY_ARGS, *extra]) == 2
        assert why in one_line(capsys.readouterr().err)
    assert (tree(str(theirs)), tree(prepared)) == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert train_main([prepared, "-o", str(empty), "--epochs", "1", *TINY_ARGS]) == 0
    assert json.load(open(empty / ".fxh-run"))["kind"] == "run"
    capsys.readouterr()
    assert train_main([prepared, "-o", str(empty), "--epochs", "1", *TINY_ARGS]) == 2  # a run, without --resume
    assert "already holds a run" in one_line(capsys.readouterr().err)


# --- checkpoints whole through a kill at any instant ------------------------------------------------
class Killed(BaseException):
    """The process dies here (a BaseException, like a signal's: no ``except Exception`` stops it)."""


def kill_before_file_operation(monkeypatch, folder, n):
    """Make the n-th file operation below ``folder`` (a folder made, a file written, renamed or
    removed) raise Killed before it happens, leaving the disk as a kill at that instant would."""
    folder = os.path.abspath(folder)
    count = 0

    def guard(operation, path_arg=0):
        def guarded(*args, **kwargs):
            nonlocal count
            if os.path.abspath(os.fspath(args[path_arg])).startswith(folder):
                count += 1
                if count == n:
                    raise Killed
            return operation(*args, **kwargs)
        return guarded

    for name in ("mkdir", "replace", "rename", "remove", "unlink", "rmdir"):
        monkeypatch.setattr(os, name, guard(getattr(os, name)))
    monkeypatch.setattr(shutil, "rmtree", guard(shutil.rmtree))
    monkeypatch.setattr(safetensors_torch, "save_file", guard(safetensors_torch.save_file, path_arg=1))


@pytest.mark.slow
def test_a_kill_between_any_two_file_operations_of_a_save_resumes_to_the_same_weights(prepared, reference,
                                                                                      tmp_path, monkeypatch):
    monkeypatch.setattr("fxh_model.training.trainer.plot_losses", lambda rows, path: None)  # not a checkpoint; slow
    n = 0
    while True:
        n += 1
        run = str(tmp_path / f"killed-{n}")
        checkpoints = os.path.join(run, CHECKPOINTS)
        with monkeypatch.context() as m:
            kill_before_file_operation(m, checkpoints, n)
            try:
                train(prepared, run, TrainOptions(epochs=2, **TINY))
                break  # no n-th operation: every instant of both saves has been tried
            except Killed:
                pass
        if os.path.isdir(checkpoints):  # what a kill inside an atomic write leaves (here its cleanup ran)
            open(os.path.join(checkpoints, ".last.json.99999.partial"), "w").close()
        train(prepared, run, TrainOptions(epochs=2, resume=True, **TINY))
        assert same_weights(load_checkpoint(run)[0], reference), f"killed before file operation {n}"
        named = {read_pointer(run, p)["folder"] for p in ("last", "best")}
        assert set(os.listdir(checkpoints)) == named | {"last.json", "best.json"}
    # per save: the folder, its 3 files, the pointers; then the superseded folder's removal
    assert n > 12, f"only {n - 1} file operations seen"


@pytest.fixture(scope="module")
def two_epochs_and_the_first(prepared, tmp_path_factory):
    """A run at epoch 2, and a copy of its epoch-1 checkpoint folder."""
    root = tmp_path_factory.mktemp("mixed")
    run = str(root / "run")
    train(prepared, run, TrainOptions(epochs=1, **TINY))
    first = str(root / "epoch-1")
    shutil.copytree(os.path.join(run, CHECKPOINTS, read_pointer(run, "last")["folder"]), first)
    train(prepared, run, TrainOptions(epochs=2, resume=True, **TINY))
    return run, first


@pytest.mark.parametrize("member", [WEIGHTS, OPTIM, STATE])
def test_resume_refuses_a_checkpoint_whose_files_disagree(member, prepared, two_epochs_and_the_first, tmp_path,
                                                          capsys):
    run, first = two_epochs_and_the_first
    run = shutil.copytree(run, str(tmp_path / "run"))
    shutil.copyfile(os.path.join(first, member),  # another epoch's file in the epoch-2 checkpoint
                    os.path.join(run, CHECKPOINTS, read_pointer(run, "last")["folder"], member))
    before = tree(run)
    assert train_main([prepared, "-o", run, "--epochs", "3", "--resume", *TINY_ARGS]) == 2
    line = one_line(capsys.readouterr().err)
    assert f"{member}: inconsistent checkpoint: this file is of epoch 1" in line and "names epoch 2" in line
    assert tree(run) == before


# --- the dataset -----------------------------------------------------------------------------------
def test_train_refuses_a_dataset_that_fails_validate(prepared_copy, tmp_path, capsys):
    shard = os.path.join(prepared_copy, "shard-000000.tar")
    with open(shard, "r+b") as f:
        f.truncate(os.path.getsize(shard) - 1024)
    run = str(tmp_path / "run")
    assert train_main([prepared_copy, "-o", run, *TINY_ARGS]) == 2
    line = one_line(capsys.readouterr().err)
    assert "shard-000000.tar" in line and f"fxh-data validate {prepared_copy}" in line
    assert not os.path.exists(run)


def _non_finite_tensors(run):
    out = []
    for root, _, files in os.walk(os.path.join(run, CHECKPOINTS)):
        for name in files:
            if name.endswith(".safetensors"):
                out += [f"{name}:{k}" for k, v in load_weights(os.path.join(root, name)).items()
                        if v.is_floating_point() and not torch.isfinite(v).all()]
    return out


def test_a_huge_learning_rate_stops_training_before_any_nan_is_saved(prepared, tmp_path, capsys):
    run = str(tmp_path / "run")
    assert train_main([prepared, "-o", run, *TINY_ARGS, "--lr", "1e30"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "epoch 1:" in line and "training diverged" in line and "no checkpoint was written" in line
    assert read_pointer(run, "last") is None and not _non_finite_tensors(run)


def _sample_of_the_train_split(folder):
    m = json.load(open(os.path.join(folder, "manifest.json")))
    key = m["splits"]["codetalker"]["train"][0]
    return m, next(s for s in m["samples"] if s["key"] == key)


def test_a_nan_in_the_data_is_refused_before_training_and_the_last_checkpoint_kept(prepared_copy, tmp_path, capsys):
    run = str(tmp_path / "run")
    assert train_main([prepared_copy, "-o", run, "--epochs", "1", *TINY_ARGS]) == 0
    _, rec = _sample_of_the_train_split(prepared_copy)
    with open(os.path.join(prepared_copy, rec["shard"]), "r+b") as f:  # bit rot after the run began
        f.seek(rec["members"]["vertices.npy"]["data_offset"])
        f.write(np.full(3, np.nan, np.float32).tobytes())
    before = tree(run)
    assert train_main([prepared_copy, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS]) == 2
    line = one_line(capsys.readouterr().err)
    assert f"{rec['shard']}: {rec['key']}.vertices.npy: non-finite values" in line
    assert tree(run) == before and not _non_finite_tensors(run)


def test_train_refuses_absurd_values_that_validate_refuses_though_every_checksum_agrees(prepared_copy, tmp_path,
                                                                                      capsys):
    """A sample ×1e20 (finite in float32) with its member's, its shard's and the manifest's
    checksums made to fit: validate's bound alone refuses it, and so does fxh-train, before
    anything is written."""
    import hashlib

    from fxh_data.dataset.manifest import seal
    from fxh_data.dataset.validate import validate

    m, rec = _sample_of_the_train_split(prepared_copy)
    member = rec["members"]["vertices.npy"]
    shard = os.path.join(prepared_copy, rec["shard"])
    with open(shard, "r+b") as f:
        f.seek(member["data_offset"])
        data = np.frombuffer(f.read(member["offset"] + member["size"] - member["data_offset"]), np.float32)
        f.seek(member["data_offset"])
        f.write((data * np.float32(1e20)).tobytes())
        f.seek(member["offset"])
        member["sha256"] = hashlib.sha256(f.read(member["size"])).hexdigest()
    with open(shard, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    next(sh for sh in m["shards"] if sh["name"] == rec["shard"])["sha256"] = digest
    with open(os.path.join(prepared_copy, "manifest.json"), "w") as f:
        json.dump(seal(m), f)
    errors = validate(prepared_copy).errors
    assert len(errors) == 1 and f"{rec['key']}.vertices.npy: |value| up to" in errors[0] \
        and "beyond the normalised bound 10.0" in errors[0], errors
    run = str(tmp_path / "run")
    assert train_main([prepared_copy, "-o", run, "--epochs", "1", *TINY_ARGS]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-train: error: {prepared_copy}: not a usable prepared dataset: {errors[0]}; "
        f"fxh-data validate {prepared_copy} lists every fault")
    assert not os.path.exists(run)


@pytest.fixture(scope="module")
def unlike(tiny_corpus, tmp_path_factory):
    """Datasets unlike ``prepared``: another normalisation, another frame rate, another topology."""
    root = tmp_path_factory.mktemp("unlike")
    out = {"recipe": str(root / "isotropic"), "fps": str(root / "fps5"), "vertices": str(root / "flame")}
    prepare(corpus_archives(tiny_corpus), out["recipe"], PrepareOptions(progress=False, recipe="isotropic"))
    prepare(corpus_archives(tiny_corpus), out["fps"], PrepareOptions(progress=False, fps=5))
    write_vocaset(str(root / "vocaset"), {("FaceTalk_170728_03272_TA", "sentence01"): (20, 0.4),
                                          ("FaceTalk_170811_03275_TA", "sentence22"): (20, 0.4)})
    prepare([str(root / "vocaset")], out["vertices"], PrepareOptions(corpus="vocaset", progress=False))
    return out


@pytest.mark.parametrize("differs, words", [("recipe", "with isotropic normalisation"), ("fps", "at 5 fps"),
                                            ("vertices", "has 5023 vertices")])
def test_eval_and_predict_refuse_a_dataset_unlike_the_training_data(differs, words, small_run, unlike, recording,
                                                                    tmp_path, capsys):
    dataset = unlike[differs]
    out = str(tmp_path / "p.npy")
    assert eval_main([small_run, dataset, "--no-surface", "--json"]) == 2
    assert predict_main([small_run, recording, "-o", out, "--dataset", dataset]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(words in line and "was trained on 23370 vertices at 25 fps" in line for line in err)
    assert not os.path.exists(out)


# --- fxh-predict's output --------------------------------------------------------------------------
def test_predict_never_writes_over_its_recording_a_folder_or_a_file_it_did_not_write(small_run, recording,
                                                                                     tmp_path, capsys):
    folder = os.path.dirname(recording)
    os.symlink(recording, os.path.join(folder, "link.npy"))
    os.link(recording, os.path.join(folder, "hard.npy"))
    theirs = os.path.join(folder, "theirs.npy")
    with open(theirs, "wb") as f:
        f.write(b"their data")
    before = tree(folder)
    for out, why in ((recording, "is an input"), ("link.npy", "is an input"), ("hard.npy", "is an input"),
                     (folder, "is a folder")):
        assert predict_main([small_run, recording, "-o", os.path.join(folder, out), "--force"]) == 2
        assert why in one_line(capsys.readouterr().err)
    assert predict_main([small_run, recording, "-o", theirs]) == 2
    assert "--force" in one_line(capsys.readouterr().err)
    assert tree(folder) == before
    assert predict_main([small_run, recording, "-o", theirs, "--force"]) == 0
    assert np.load(theirs).shape == (12, 23370, 3)  # 0.5 s at 25 fps


def test_predict_never_writes_inside_the_run_or_the_dataset_it_reads(small_run, prepared, recording, capsys):
    run_before, ds_before = tree(small_run), tree(prepared)
    weights = read_pointer(small_run, "last")["folder"]
    for out, extra in ((os.path.join(small_run, "config.json"), []),
                       (os.path.join(small_run, CHECKPOINTS, weights, WEIGHTS), []),
                       (os.path.join(small_run, "new.npy"), []),
                       (os.path.join(prepared, "templates.npz"), ["--dataset", prepared])):
        assert predict_main([small_run, recording, "-o", out, "--force", *extra]) == 2
        assert "an input of this command" in one_line(capsys.readouterr().err)
    assert tree(small_run) == run_before and tree(prepared) == ds_before


def test_predict_leaves_no_partial_file_on_any_error(small_run, recording, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    out.mkdir()
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF\x10\x00\x00\x00WAVEnot audio")
    assert predict_main([small_run, str(bad), "-o", str(out / "s.npy")]) == 2  # a decode error
    one_line(capsys.readouterr().err)

    def fail(exc):
        def decode(*args, **kwargs):
            raise exc
        return decode

    monkeypatch.setattr(FaceXHuBERT, "decode", fail(RuntimeError("a model error")))
    assert predict_main([small_run, recording, "-o", str(out / "s.npy")]) == 70  # a bug: EX_SOFTWARE
    assert "RuntimeError: a model error\n" in capsys.readouterr().err
    assert os.listdir(out) == []
    monkeypatch.setattr(FaceXHuBERT, "decode", fail(Interrupted(signal.SIGTERM)))
    assert predict_main([small_run, recording, "-o", str(out / "s.npy")]) == 143
    assert one_line(capsys.readouterr().err) == "fxh-predict: interrupted (SIGTERM)"
    assert os.listdir(out) == []


def test_predict_refuses_a_frames_folder_it_did_not_make_before_predicting(small_run, recording, tmp_path, capsys):
    frames = tmp_path / "s_frames"
    frames.mkdir()
    (frames / "notes.txt").write_text("mine")
    assert predict_main([small_run, recording, "-o", str(tmp_path / "s.npy"), "--frames", "obj"]) == 2
    assert "not an fxh frames folder" in one_line(capsys.readouterr().err)
    assert os.listdir(frames) == ["notes.txt"] and not [n for n in os.listdir(tmp_path) if n.startswith(("s.", ".s."))]


# --- options and signals ---------------------------------------------------------------------------
@pytest.mark.parametrize("option, value", [
    ("--epochs", "0"), ("--epochs", "-1"), ("--lr", "nan"), ("--lr", "inf"), ("--lr", "0"), ("--lr", "-1e-3"),
    ("--grad-accum", "0"), ("--gru-layers", "0"), ("--gru-hidden", "0"), ("--save-every", "0"),
    ("--grad-accum", "99999999999999999999"), ("--gru-layers", "99999999999999999999"),  # an overflow, a hang
    ("--gru-hidden", "99999999999999999999"), ("--epochs", "1" + "0" * 5000)])  # a torch error; int() refuses
def test_train_numeric_options_are_checked_at_parse_time(option, value, prepared, tmp_path, capsys):
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        train_main([prepared, "-o", str(run), "--encoder", "tiny", "--quiet", option, value])
    assert e.value.code == 2 and f"error: argument {option}" in one_line(capsys.readouterr().err)
    assert not run.exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_training_in_one_line_and_resuming_gives_the_same_weights(sig, prepared, reference, tmp_path):
    run = str(tmp_path / "run")
    cmd = [FXH_TRAIN, prepared, "-o", run, "--epochs", "2", *TINY_ARGS]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "FXH_CRASH_AT": "checkpoint:1:stall"}, start_new_session=True)
    wait_for(lambda: os.path.exists(os.path.join(run, CHECKPOINTS, "last.json")))  # epoch 1 is saved
    t = time.perf_counter()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert time.perf_counter() - t < 5 and proc.returncode == 128 + sig
    assert one_line(err) == (f"fxh-train: interrupted ({signal.Signals(sig).name}); "
                             "rerun with --resume to continue from the checkpoint of epoch 1")
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert same_weights(load_checkpoint(run)[0], reference)


# --- what a resume restores ------------------------------------------------------------------------
def _checkpoint_file(run, name):
    return os.path.join(run, CHECKPOINTS, read_pointer(run, "last")["folder"], name)


def _edit_json(path, edit):
    with open(path) as f:
        record = json.load(f)
    edit(record)
    with open(path, "w") as f:
        json.dump(record, f)


def _as_earlier_version(run):
    """The pointers as an earlier version wrote them: no digests."""
    for pointer in ("last", "best"):
        _edit_json(os.path.join(run, CHECKPOINTS, f"{pointer}.json"), lambda r: r.pop("sha256"))


def _lr_of_state(state):
    state["optimizer"]["param_groups"][0]["lr"] = 0.5


def _swap_a_shape(path):
    """A 2-D tensor's shape reversed in a safetensors header, which stays valid JSON of the same
    length (the same data then reads as another shape)."""
    with open(path, "r+b") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
        name = next(k for k, v in header.items() if k != "__metadata__" and len(v["shape"]) == 2
                    and v["shape"][0] != v["shape"][1])
        header[name]["shape"] = header[name]["shape"][::-1]
        edited = json.dumps(header, separators=(",", ":")).encode().ljust(n)
        assert len(edited) == n
        f.seek(8)
        f.write(edited)
    return name


def _flip_last_byte(path):
    with open(path, "r+b") as f:
        f.seek(-1, os.SEEK_END)
        byte = f.read(1)
        f.seek(-1, os.SEEK_END)
        f.write(bytes([byte[0] ^ 1]))


@pytest.mark.parametrize("member, edit", [
    (STATE, lambda p: _edit_json(p, _lr_of_state)),  # the learning rate a resume would take
    (STATE, lambda p: _edit_json(p, lambda s: s.update(best_val=0.0))),
    (OPTIM, _flip_last_byte),  # a generator's state or Adam's moments
    (OPTIM, _swap_a_shape),
    (WEIGHTS, _swap_a_shape),
    ("config.json", lambda p: _edit_json(p, lambda c: c["model"].update(gru_hidden=8)))])
def test_resume_refuses_any_restored_state_edited_since_its_save(member, edit, prepared, small_run, tmp_path, capsys):
    run = shutil.copytree(small_run, str(tmp_path / "run"))
    edit(os.path.join(run, member) if member == "config.json" else _checkpoint_file(run, member))
    before = tree(run)
    assert train_main([prepared, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("fxh-train: error: ") and line.endswith(
        f"{member}: tampered or corrupted checkpoint: its sha256 is not the one last.json recorded when it was saved; "
        "refusing to use it"), line
    assert tree(run) == before


def test_resume_refuses_an_edited_learning_rate_without_digests_and_a_differing_lr(prepared, small_run, tmp_path,
                                                                                   capsys):
    run = shutil.copytree(small_run, str(tmp_path / "run"))
    _as_earlier_version(run)
    args = [prepared, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS]
    assert train_main([*args, "--lr", "5e-4"]) == 2  # an explicit --lr is one of the run's options
    assert one_line(capsys.readouterr().err) == (
        f"fxh-train: error: {run} was started with --lr 0.001 (not 0.0005): resume with the same options "
        "(only --epochs, --workers, --device, --save-every, --compile may change)")
    _edit_json(_checkpoint_file(run, STATE), _lr_of_state)
    before = tree(run)
    assert train_main(args) == 2
    assert one_line(capsys.readouterr().err) == (
        "fxh-train: error: optim.safetensors: inconsistent checkpoint: its optimiser's lr is 0.5, the run's options "
        "give 0.001; refusing to use it")
    assert tree(run) == before


def test_resume_refuses_another_dataset_and_takes_the_same_one_anywhere(tiny_corpus, prepared, prepared_copy,
                                                                        small_run, tmp_path, capsys):
    other = str(tmp_path / "float16")  # the same corpus, topology, frame rate and recipe; other vertex values
    prepare(corpus_archives(tiny_corpus), other, PrepareOptions(progress=False, vertex_dtype="float16"))
    run = shutil.copytree(small_run, str(tmp_path / "run"))
    seal = json.load(open(os.path.join(prepared, "manifest.json")))["manifest_sha256"]
    theirs = json.load(open(os.path.join(other, "manifest.json")))["manifest_sha256"]
    assert json.load(open(os.path.join(run, "config.json")))["dataset"]["manifest_sha256"] == seal
    before = tree(run)
    assert train_main([other, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-train: error: {run} was trained on {prepared} (manifest_sha256 {seal}), {other} is another dataset "
        f"(manifest_sha256 {theirs}): resume with the dataset it started on")
    assert tree(run) == before
    assert train_main([prepared_copy, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS]) == 0  # moved: the same
    assert read_pointer(run, "last")["epoch"] == 2


def test_predict_refuses_weights_whose_header_shape_was_edited(small_run, recording, tmp_path, capsys):
    run = shutil.copytree(small_run, str(tmp_path / "run"))
    name = _swap_a_shape(_checkpoint_file(run, WEIGHTS))
    out = str(tmp_path / "p.npy")
    assert predict_main([run, recording, "-o", out]) == 2
    assert one_line(capsys.readouterr().err).endswith(
        "weights.safetensors: tampered or corrupted checkpoint: its sha256 is not the one best.json recorded when it "
        "was saved; refusing to use it")
    _as_earlier_version(run)  # no digest to catch it: the shapes are checked against the model's
    assert predict_main([run, recording, "-o", out]) == 2
    line = one_line(capsys.readouterr().err)
    assert f"weights.safetensors: weights do not fit the model ({name} has shape" in line, line
    assert not os.path.exists(out)
