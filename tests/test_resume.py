"""prepare killed with SIGKILL resumes to byte-identical output, without redoing finished work."""

import glob
import hashlib
import json
import os
import resource
import signal
import subprocess
import sys
import time

import pytest
from conftest import corpus_archives
from kit import file_hashes


def run_until(cmd, ready, timeout=60.0):
    """Start ``cmd``; SIGKILL it as soon as ``ready()`` holds. Returns True if it was killed."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.time() + timeout
    while proc.poll() is None and time.time() < end:
        if ready():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.002)
    proc.wait()
    return False


def check_no_partial_final_files(out):
    records = {os.path.basename(p)[:-5]: json.load(open(p))
               for p in glob.glob(os.path.join(out, ".fxh-work", "shards", "*.json"))}
    for shard in glob.glob(os.path.join(out, "shard-*.tar")):
        rec = records.get(os.path.basename(shard))
        # a shard under its final name is complete: it was renamed only after being fsynced
        data = open(shard, "rb").read()
        assert data.endswith(b"\0" * 1024)
        if rec:
            assert len(data) == rec["size"] and hashlib.sha256(data).hexdigest() == rec["sha256"]
    assert not os.path.exists(os.path.join(out, "manifest.json"))


def test_sigkill_in_both_stages_then_resume_is_identical(tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    cmd = [sys.executable, "-m", "fxh_cli.data", "prepare", *corpus_archives(tiny_corpus), "-o", out,
           "--jobs", "1", "--quiet", "--shard-mb", "3"]
    markers = lambda: glob.glob(os.path.join(out, ".fxh-work", "tasks", "*.json"))  # noqa: E731
    shard_records = lambda: glob.glob(os.path.join(out, ".fxh-work", "shards", "*.json"))  # noqa: E731

    assert run_until(cmd, lambda: len(markers()) >= 2), "prepare finished before the first kill"
    check_no_partial_final_files(out)
    done = {p: os.stat(p).st_mtime_ns for p in markers()}
    assert 2 <= len(done) < len(corpus_archives(tiny_corpus))

    assert run_until(cmd, lambda: len(shard_records()) >= 1), "prepare finished before the second kill"
    check_no_partial_final_files(out)
    assert all(os.stat(p).st_mtime_ns == t for p, t in done.items()), "finished tasks were redone"
    shards_done = {os.path.join(out, os.path.basename(p)[:-5]) for p in shard_records()}
    shards_done = {p: os.stat(p).st_mtime_ns for p in shards_done}

    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert file_hashes(out) == file_hashes(prepared)
    assert (open(os.path.join(out, "manifest.json"), "rb").read()
            == open(os.path.join(prepared, "manifest.json"), "rb").read())
    assert not os.path.exists(os.path.join(out, ".fxh-work"))
    assert all(os.stat(p).st_mtime_ns == t for p, t in shards_done.items()), "finished shards were rewritten"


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
