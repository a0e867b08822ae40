"""Reliability: damage is always caught, kills at any point resume to identical bytes, inputs are
never modified, untrusted files execute nothing, resources stay bounded."""

import glob
import hashlib
import json
import os
import pickle
import resource
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import corpus_archives
from kit import file_hashes

from fxh_data.dataset.validate import validate
from fxh_data.errors import InputError
from fxh_data.io.safe_pickle import load_restricted


# --- validate catches any single flipped byte ---------------------------------------------------
def _positions(path, n, rng):
    size = os.path.getsize(path)
    return sorted({0, 100, 148, 511, 512, size - 1, size - 600, *rng.integers(0, size, n).tolist()})


def test_any_flipped_byte_fails_validate(prepared_copy):
    rng = np.random.default_rng(0)
    m = json.load(open(os.path.join(prepared_copy, "manifest.json")))
    s = m["samples"][0]["members"]
    targets = {"shard-000000.tar": _positions(os.path.join(prepared_copy, "shard-000000.tar"), 40, rng)
               + [s["vertices.npy"]["offset"] + 10, s["vertices.npy"]["data_offset"], s["json"]["offset"] + 1,
                  s["audio.npy"]["data_offset"] - 1],
               "manifest.json": _positions(os.path.join(prepared_copy, "manifest.json"), 60, rng),
               "templates.npz": _positions(os.path.join(prepared_copy, "templates.npz"), 10, rng)}
    checked = 0
    for name, positions in targets.items():
        path = os.path.join(prepared_copy, name)
        for pos in positions:
            with open(path, "r+b") as f:
                f.seek(pos)
                b = f.read(1)
                f.seek(pos)
                f.write(bytes([b[0] ^ 0x01]))
            rep = validate(prepared_copy)
            assert not rep.ok, f"{name} byte {pos} flipped, validate passed"
            assert any(name in e or "manifest" in e for e in rep.errors), rep.errors
            with open(path, "r+b") as f:  # restore
                f.seek(pos)
                f.write(b)
            checked += 1
    assert validate(prepared_copy).ok and checked >= 100


def test_index_pointing_outside_its_shard_fails(prepared_copy):
    from fxh_data.dataset.manifest import seal

    path = os.path.join(prepared_copy, "manifest.json")
    m = json.load(open(path))
    m["samples"][-1]["members"]["vertices.npy"]["offset"] = m["shards"][-1]["size"] + 4096
    with open(path, "w") as f:
        json.dump(seal(m), f)  # a consistent checksum: only the index is wrong
    rep = validate(prepared_copy)
    assert not rep.ok and any("outside the shard" in e for e in rep.errors)


# --- SIGKILL at many points ---------------------------------------------------------------------
# Deterministic kill points (fxh_data.faults): after each stage-1 task, each shard, the templates
# and the manifest, with 1 and 2 jobs. The process group dies by SIGKILL there, as in a power cut;
# a run that finishes instead fails the test.
# Counts are per process: with 2 workers over the tiny corpus' 4 archives and 2 shards, only the
# points that some worker is sure to reach are used.
KILL_POINTS = [(1, p) for p in ("task:1", "task:2", "task:3", "task:4", "shard:1", "shard:2", "templates:1",
                                "manifest:1")] + [(2, p) for p in ("task:1", "task:2", "shard:1", "templates:1",
                                                                   "manifest:1")]


def _prepare_cmd(corpus, out, jobs):
    return [sys.executable, "-m", "fxh_cli.data", "prepare", *corpus_archives(corpus), "-o", out,
            "--jobs", str(jobs), "--quiet", "--shard-mb", "3"]


@pytest.mark.parametrize("jobs, point", KILL_POINTS)
def test_sigkill_anywhere_then_rerun_is_identical(jobs, point, tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    proc = subprocess.run(_prepare_cmd(tiny_corpus, out, jobs), capture_output=True, start_new_session=True,
                          env={**os.environ, "FXH_CRASH_AT": point}, timeout=120)
    assert proc.returncode == -signal.SIGKILL, f"not killed at {point}: the run finished"
    # nothing under a final name is partial
    for shard in glob.glob(os.path.join(out, "shard-*.tar")):
        with open(shard, "rb") as f:
            assert f.read()[-1024:] == b"\0" * 1024
    for marker in glob.glob(os.path.join(out, ".fxh-work", "*", "*.json")):
        json.load(open(marker))
    r = subprocess.run(_prepare_cmd(tiny_corpus, out, 3 - jobs), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    if point == "manifest:1":  # killed after the manifest: the dataset was complete already
        assert "up to date" in r.stdout
    assert not os.path.exists(os.path.join(out, ".fxh-work"))
    assert not [n for n in os.listdir(out) if n.endswith(".partial")]
    assert file_hashes(out) == file_hashes(prepared)
    assert (open(os.path.join(out, "manifest.json"), "rb").read()
            == open(os.path.join(prepared, "manifest.json"), "rb").read())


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


# --- untrusted pickles --------------------------------------------------------------------------
class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/fxh-pickle-pwned",))


def test_restricted_unpickler_admits_plain_data_only(tmp_path):
    plain = {"F1": np.arange(12, dtype=np.float64).reshape(4, 3), "meta": [1, 2.5, "x", (3, None)]}
    for protocol in (2, 4, 5):
        got = load_restricted(pickle.dumps(plain, protocol=protocol), "templates.pkl")
        np.testing.assert_array_equal(got["F1"], plain["F1"])
        assert got["meta"] == plain["meta"]
    for evil in (_Payload(), {"ok": np.zeros(3), "bad": _Payload()}, [shutil.rmtree]):
        with pytest.raises(InputError) as e:
            load_restricted(pickle.dumps(evil), "templates.pkl")
        assert "refused global" in str(e.value) and str(e.value).startswith("templates.pkl: ")
    assert not os.path.exists("/tmp/fxh-pickle-pwned")


def test_no_unrestricted_pickle_load_in_the_code():
    root = os.path.dirname(os.path.dirname(__file__))
    for folder in ("fxh_data", "model", "cli"):
        for path in glob.glob(os.path.join(root, folder, "**", "*.py"), recursive=True):
            text = open(path).read()
            assert "pickle.load(" not in text and "pickle.loads(" not in text, path
            assert "allow_pickle=True" not in text, path
            for line in text.splitlines():
                if "torch.load(" in line:
                    assert "weights_only=True" in line, (path, line)


# --- resources ----------------------------------------------------------------------------------
def _limited(limit_bytes):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


@pytest.mark.parametrize("limit", [1_500_000, 2_500_000])  # in staging; in writing shards and templates
def test_disk_full_is_a_clear_error_and_leaves_no_corrupt_shard(tiny_corpus, prepared, tmp_path, limit):
    out = str(tmp_path / "ds")
    cmd = _prepare_cmd(tiny_corpus, out, 1)
    r = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_limited(limit))
    assert r.returncode == 1
    err = r.stderr.strip()
    assert err.count("\n") == 0 and "File too large" in err and "rerun the same command to resume" in err
    assert "Traceback" not in err
    assert not os.path.exists(os.path.join(out, "manifest.json"))
    for shard in glob.glob(os.path.join(out, "shard-*.tar")):  # any shard under its final name is whole
        rec = os.path.join(out, ".fxh-work", "shards", os.path.basename(shard) + ".json")
        assert hashlib.sha256(open(shard, "rb").read()).hexdigest() == json.load(open(rec))["sha256"]
    r = subprocess.run(cmd, capture_output=True, text=True)  # space is back: resume
    assert r.returncode == 0, r.stderr
    assert file_hashes(out) == file_hashes(prepared)


@pytest.mark.slow
def test_peak_memory_does_not_grow_with_the_corpus(tmp_path):
    from fxh_data.prepare.synth import SynthOptions, synth

    peaks = []
    for n, sentences in ((1, (1, 41)), (3, (1, 2, 3, 41, 42, 43))):
        corpus = str(tmp_path / f"c{n}")
        synth(corpus, SynthOptions(subjects=("F2", "M3"), sentences=sentences, seconds=1.0), progress=False)
        code = ("import resource, sys; from fxh_cli.data import main; main(sys.argv[1:]); "
                "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
        r = subprocess.run([sys.executable, "-c", code, "prepare", *corpus_archives(corpus), "-o", corpus + "-out",
                            "--jobs", "1", "--quiet"], capture_output=True, text=True, check=True)
        peaks.append(int(r.stdout.strip().splitlines()[-1]))
    assert peaks[1] < 1.15 * peaks[0], f"peak RSS {peaks[0]} KiB for 4 sequences, {peaks[1]} KiB for 12"
