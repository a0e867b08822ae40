"""fxh-train / fxh-predict / fxh-eval on prepared shards, with the tiny random encoder."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from kit import wav_bytes  # noqa: E402

from fxh_cli.evaluate import main as eval_main  # noqa: E402
from fxh_cli.predict import main as predict_main  # noqa: E402
from fxh_cli.train import main as train_main  # noqa: E402
from fxh_data.assets import SPEECH_WAV  # noqa: E402
from fxh_model.checkpoint import load_checkpoint, read_pointer, resolve  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402

TINY = dict(encoder="tiny", lr=1e-3, freeze="conv", progress=False)


@pytest.fixture(scope="module")
def run(prepared, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run") / "run")
    train(prepared, out, TrainOptions(epochs=2, **TINY))
    return out


def test_run_directory_has_checkpoints_metrics_and_plot(run):
    last = read_pointer(run, "last")
    folder = f"epoch-0002-{last['checkpoint']}"  # no val split: best is the final epoch too
    assert last["folder"] == read_pointer(run, "best")["folder"] == folder
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["best.json", folder, "last.json"]
    for name in (".fxh-run", "config.json", "templates.npz", "metrics.jsonl", "metrics.csv", "loss.png",
                 *(f"checkpoints/{folder}/{f}" for f in ("weights.safetensors", "optim.safetensors", "state.json"))):
        assert os.path.getsize(os.path.join(run, name)) > 0, name
    rows = [json.loads(line) for line in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["epoch"] for r in rows] == [1, 2] and all(r["train_loss"] > 0 for r in rows)
    assert open(os.path.join(run, "loss.png"), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    cfg = json.load(open(os.path.join(run, "config.json")))
    assert cfg["model"]["encoder"] == "tiny" and cfg["dataset"]["synthetic"] is True
    assert not any(name.endswith((".pt", ".pth", ".pkl")) for _, _, names in os.walk(run) for name in names)


def test_a_run_its_checkpoint_folder_and_its_weights_file_all_resolve(run):
    folder = os.path.join(run, "checkpoints", read_pointer(run, "best")["folder"])
    weights = os.path.join(folder, "weights.safetensors")
    assert resolve(run) == (weights, run)
    for given in (folder, weights):
        assert resolve(given)[0] == weights and os.path.samefile(resolve(given)[1], run)


def test_interrupted_and_resumed_training_ends_with_the_same_weights(prepared, run, tmp_path):
    out = str(tmp_path / "resumed")
    train(prepared, out, TrainOptions(epochs=1, **TINY))
    train(prepared, out, TrainOptions(epochs=2, resume=True, **TINY))
    a, b = load_checkpoint(run)[0], load_checkpoint(out)[0]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows_a = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    rows_b = [json.loads(x) for x in open(os.path.join(out, "metrics.jsonl"))]
    assert [r["train_loss"] for r in rows_a] == [r["train_loss"] for r in rows_b]


def test_training_twice_is_deterministic(prepared, run, tmp_path):
    out = str(tmp_path / "again")
    train(prepared, out, TrainOptions(epochs=2, **TINY))
    a, b = load_checkpoint(run)[0], load_checkpoint(out)[0]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_predict_any_rate_in_raw_units(run, tmp_path, capsys):
    out = str(tmp_path / "speech.npy")
    assert predict_main([run, SPEECH_WAV, "-o", out, "--subject", "F3", "--emotion", "expressive"]) == 0
    seq = np.load(out)
    assert seq.shape == (288, 23370, 3) and seq.dtype == np.float32  # 11.52 s at 25 fps
    raw_template = np.load(os.path.join(run, "templates.npz"))["F3.raw"]
    assert np.abs(seq - raw_template).max() < 0.2 * np.ptp(raw_template)  # raw units, around the template
    short = tmp_path / "short.wav"
    t = np.arange(8000) / 8000
    short.write_bytes(wav_bytes(0.3 * np.sin(2 * np.pi * 200 * t) * np.sin(np.pi * t), 8000))
    out2 = str(tmp_path / "short.npy")
    assert predict_main([run, str(short), "-o", out2, "--subject", "F1", "--frames", "obj"]) == 0
    frames = sorted(os.listdir(str(tmp_path / "short_frames")))
    assert frames[0] == ".fxh-frames" and len(frames[1:]) == 25 and frames[1] == "frame_00001.obj"  # marker first
    printed = capsys.readouterr().out
    assert "288 frames" in printed and "25 frames" in printed


def test_long_recording_in_windows_matches_one_pass_within_the_window(run, tmp_path):
    """Windowed prediction equals a single pass where the window covers the whole recording."""
    from fxh_data.prepare.normalize import SubjectStats
    from fxh_model.checkpoint import load_run
    from fxh_model.inference.predict import predict_file

    model, cfg, _ = load_run(run)
    tmpl = np.load(os.path.join(run, "templates.npz"))["F1.normalised"]
    stats = SubjectStats.from_json(cfg["dataset"]["normalisation"]["subjects"]["F1"])
    one = predict_file(model, SPEECH_WAV, str(tmp_path / "one.npy"), tmpl, stats, 0, 0)
    windowed = predict_file(model, SPEECH_WAV, str(tmp_path / "win.npy"), tmpl, stats, 0, 0,
                            window_s=3.0, context_s=1.0)
    a, b = np.load(one["npy"]), np.load(windowed["npy"])
    assert a.shape == b.shape
    # the GRU state carries across windows; only the encoder's view of the edges differs
    assert np.abs(a - b).max() < 0.05 * np.abs(a - tmpl.mean()).max()


def test_eval_json_has_metrics_and_baselines(run, prepared, capsys):
    assert eval_main([run, prepared, "--split", "test", "--json", "--no-surface"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["results"]) == {"model", "template", "mean_offset"}
    for res in r["results"].values():
        assert {"mve", "mve_raw", "lve", "lve_raw", "fdd", "fdd_raw"} <= set(res)
    assert r["results"]["template"]["lve"] > 0


def test_cli_errors_are_one_line(prepared, tmp_path, capsys):
    assert train_main([prepared, "-o", str(tmp_path / "r"), "--encoder", "no-such/model", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot load HuBERT encoder 'no-such/model'" in err
    assert predict_main([str(tmp_path / "nope"), SPEECH_WAV, "-o", str(tmp_path / "x.npy")]) == 2
    assert "no such file or run directory" in capsys.readouterr().err


def test_eval_with_the_surface_distance(run, prepared, capsys):
    pytest.importorskip("numba")
    split = ["--preset", "codetalker", "--split", "test-B"]  # one sequence: the surface metric costs per frame
    assert eval_main([run, prepared, *split, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    for name, res in r["results"].items():
        # the distance to the surface never exceeds the distance to the corresponding vertex
        assert 0 < res["mfve_raw"] <= res["mve_raw"] + 1e-6 and 0 < res["mfve"] <= res["mve"] + 1e-9, name
    assert eval_main([run, prepared, *split]) == 0
    table = capsys.readouterr().out
    assert "MFVE raw" in table and "mean_offset" in table


FAST = dict(TINY, gru_hidden=16, preset="codetalker")  # 4 training sequences of 6 to 8 frames


def _weights(run):
    return load_checkpoint(run)[0]


@pytest.fixture(scope="module")
def batch2(prepared, tmp_path_factory):
    """One epoch at batch 2: two steps."""
    out = str(tmp_path_factory.mktemp("batch2") / "run")
    train(prepared, out, TrainOptions(epochs=1, batch_size=2, **FAST))
    return out


def test_batched_training_reads_the_same_through_worker_processes(prepared, batch2, tmp_path):
    """The shards read by two forked DataLoader workers or in the training process: the same
    weights; the run records the batch size and the workers."""
    run = str(tmp_path / "workers")
    train(prepared, run, TrainOptions(epochs=1, batch_size=2, workers=2, **FAST))
    a, b = _weights(batch2), _weights(run)
    assert all(torch.equal(a[k], b[k]) for k in a)
    cfg = json.load(open(os.path.join(run, "config.json")))
    assert cfg["train"]["batch_size"] == 2 and cfg["train"]["workers"] == 2


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_trains_with_finite_losses_and_is_recorded(prepared, batch2, tmp_path, precision):
    run = str(tmp_path / precision)
    r = train(prepared, run, TrainOptions(epochs=1, batch_size=2, precision=precision, **FAST))
    assert all(math.isfinite(m["train_loss"]) and m["train_loss"] > 0 for m in r["metrics"])
    assert json.load(open(os.path.join(run, "config.json")))["train"]["precision"] == precision
    a, b = _weights(run), _weights(batch2)
    assert all(torch.isfinite(v).all() for v in a.values())
    assert not torch.equal(a["fc.weight"], b["fc.weight"])  # autocast did compute in lower precision


@pytest.mark.parametrize("flag, value, words", [("--batch-size", "0", "must be an integer from 1"),
                                                ("--workers", "-1", "must be an integer from 0"),
                                                ("--precision", "fp8", "invalid choice")])
def test_the_new_training_options_refuse_bad_values_in_one_line(prepared, tmp_path, capsys, flag, value, words):
    with pytest.raises(SystemExit) as exit_:
        train_main([prepared, "-o", str(tmp_path / "r"), flag, value, "--quiet"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert words in err[-1] and flag in err[-1]
    assert not os.path.exists(tmp_path / "r")


def test_adam_is_fused_where_torch_has_it_and_updates_as_the_unfused_one():
    from fxh_model.training.trainer import adam

    torch.manual_seed(0)
    start = torch.randn(300, 40)
    fused, plain = torch.nn.Parameter(start.clone()), torch.nn.Parameter(start.clone())
    optimizers = adam([fused], 1e-3), torch.optim.Adam([plain], lr=1e-3)
    assert optimizers[0].param_groups[0]["fused"]  # torch 2.13 has the CPU kernel
    for step in range(5):
        grad = torch.randn(start.shape, generator=torch.Generator().manual_seed(step))
        for p, opt in zip((fused, plain), optimizers, strict=True):
            p.grad = grad.clone()
            opt.step()
    torch.testing.assert_close(fused.detach(), plain.detach(), rtol=1e-6, atol=1e-8)


def test_resume_refuses_other_training_options_and_takes_more_epochs(prepared, run, tmp_path, capsys):
    import shutil

    copy = str(tmp_path / "run")
    shutil.copytree(run, copy)
    base = [prepared, "-o", copy, "--encoder", "tiny", "--lr", "1e-3", "--freeze", "conv", "--quiet", "--resume"]
    assert train_main([*base, "--epochs", "3", "--batch-size", "3", "--precision", "bf16"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--batch-size 1 (not 3)" in err and "--precision fp32 (not bf16)" in err and "--lr" not in err
    assert read_pointer(copy, "last")["epoch"] == 2  # nothing trained
    assert train_main([*base, "--epochs", "1"]) == 2  # fewer epochs than it has: refused, not reported as done
    err = capsys.readouterr().err.strip()
    assert err == (f"fxh-train: error: {copy} has trained 2 epochs already: --epochs 1 asks for fewer; "
                   "--epochs 3 or more continues it")
    assert train_main([*base, "--epochs", "3"]) == 0  # more epochs: the same run, continued
    assert read_pointer(copy, "last")["epoch"] == 3


def test_a_resumed_fp16_run_keeps_its_loss_scale_and_ends_as_an_uninterrupted_one(prepared, tmp_path):
    """fp16's GradScaler state is in the checkpoint: 2 epochs resumed to 3 give the weights, losses
    and scaler state of 3 uninterrupted epochs. lr 1 makes the scaled gradients overflow, so the
    scale backs off from its 2^16 start and a scaler started afresh on resume (a checkpoint of an
    earlier version, which lacks the state: it still resumes) trains other weights."""
    opts = dict(FAST, lr=1.0, precision="fp16")
    ref, out, old = (str(tmp_path / name) for name in ("ref", "resumed", "old"))
    train(prepared, ref, TrainOptions(epochs=3, **opts))
    train(prepared, out, TrainOptions(epochs=2, **opts))
    scale = load_checkpoint(out)[2]["scaler"]
    assert scale["scale"] < 2.0**16 and scale["growth_interval"] == 2000  # backed off: the test can tell
    import shutil

    shutil.copytree(out, old)
    state = os.path.join(old, "checkpoints", read_pointer(old, "last")["folder"], "state.json")
    with open(state) as f:
        st = json.load(f)
    del st["scaler"]
    with open(state, "w") as f:
        json.dump(st, f)
    for pointer in ("last", "best"):  # an earlier version's pointers record no digests
        path = os.path.join(old, "checkpoints", f"{pointer}.json")
        record = json.load(open(path))
        del record["sha256"]
        with open(path, "w") as f:
            json.dump(record, f)
    train(prepared, out, TrainOptions(epochs=3, resume=True, **opts))
    train(prepared, old, TrainOptions(epochs=3, resume=True, **opts))
    (a, _, sa), (b, _, sb), (c, _, sc) = (load_checkpoint(r) for r in (ref, out, old))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert sa["scaler"] == sb["scaler"] and [r["train_loss"] for r in sa["metrics"]] == \
        [r["train_loss"] for r in sb["metrics"]]
    assert sc["scaler"] != sa["scaler"] and not torch.equal(a["fc.weight"], c["fc.weight"])


def test_a_batch_larger_than_the_train_split_is_refused_before_anything_is_written(prepared, tmp_path, capsys):
    from fxh_data.dataset.reader import PreparedDataset

    n = len(PreparedDataset(prepared).split("train", "faceXhubert"))  # the dataset's default preset
    args = ["--encoder", "tiny", "--freeze", "conv", "--gru-hidden", "16", "--epochs", "1", "--quiet"]
    run = tmp_path / "run"
    assert train_main([prepared, "-o", str(run), "--batch-size", str(n + 1), *args]) == 2
    assert capsys.readouterr().err == (
        f"fxh-train: error: --batch-size {n + 1} with 1 process is more than the {n} sequences of the faceXhubert "
        f"train split: every step would see all {n}; use --batch-size {n} or less\n")
    assert not run.exists()
    assert train_main([prepared, "-o", str(run), "--batch-size", str(n), *args]) == 0  # all of them: one step
    assert read_pointer(str(run), "last")["epoch"] == 1


@pytest.mark.parametrize("batch, world, fits", [(4, 2, "use --batch-size 3 or less"),
                                                (1, 8, "use at most 7 processes")])
def test_the_global_batch_is_what_is_checked_under_torchrun(batch, world, fits):
    from fxh_model.training.trainer import _check_batch

    _check_batch(3, 2, 7, "codetalker")  # 6 of 7: fits
    with pytest.raises(ValueError) as exc:
        _check_batch(batch, world, 7, "codetalker")
    assert str(exc.value) == (f"--batch-size {batch} with {world} processes is more than the 7 sequences of the "
                              f"codetalker train split: every step would see all 7; {fits}")


def test_an_unreachable_hub_fails_in_one_quick_line(prepared, tmp_path):
    """The default encoder, not cached, the hub on for the client but not there (a closed port on
    127.0.0.1): one request, then one line saying what to pass, instead of the hub client's retries."""
    import socket
    import subprocess
    import sys
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")}
    env.update(HF_ENDPOINT=f"http://127.0.0.1:{port}", HF_HOME=str(tmp_path / "hf-home"))
    run = tmp_path / "run"
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    t = time.perf_counter()
    r = subprocess.run([exe, prepared, "-o", str(run), "--epochs", "1", "--quiet"], capture_output=True, text=True,
                       env=env, timeout=120)
    seconds = time.perf_counter() - t
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"fxh-train: error: cannot fetch HuBERT encoder 'facebook/hubert-base-ls960': the hub "
                               f"http://127.0.0.1:{port} cannot be reached (") and "pass --encoder FOLDER" in lines[0]
    # the hub client's retries alone took ~40 s; the start-up is ~5 s on two cores, ~20 s when they are busy
    assert seconds < 30, seconds
    assert not run.exists()


@pytest.mark.slow
def test_training_killed_then_resumed_has_the_same_weights(prepared, tmp_path):
    pytest.importorskip("transformers")
    from fxh_model.checkpoint import load_checkpoint

    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    args = ["--encoder", "tiny", "--freeze", "conv", "--lr", "1e-3", "--epochs", "3", "--quiet"]
    ref = str(tmp_path / "ref")
    subprocess.run([exe, prepared, "-o", ref, *args], check=True, capture_output=True)
    out = str(tmp_path / "killed")
    # it stops right after its first checkpoint (fxh_data.faults), so the kill lands before the end
    proc = subprocess.Popen([exe, prepared, "-o", out, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "FXH_CRASH_AT": "checkpoint:1:stall"})
    end = time.time() + 600  # generous: a loaded machine trains slowly, and a pass never waits this out
    while not os.path.exists(os.path.join(out, "checkpoints", "last.json")):  # the first checkpoint's pointer
        assert proc.poll() is None and time.time() < end, "training ended before its first checkpoint"
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "training finished before it could be killed"
    subprocess.run([exe, prepared, "-o", out, *args, "--resume"], check=True, capture_output=True)
    a, b = load_checkpoint(ref)[0], load_checkpoint(out)[0]
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
