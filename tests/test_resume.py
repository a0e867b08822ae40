"""prepare killed with SIGKILL resumes to byte-identical output, without redoing finished work."""

import glob
import hashlib
import json
import os
import signal
import subprocess
import sys
import time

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
