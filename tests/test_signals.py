"""Signals (fxh_cli/signals.py): SIGTERM and SIGINT stop prepare, its workers, validate and export
cleanly in one line; the rerun resumes."""

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
from conftest import corpus_archives
from kit import (
    cli,
    file_hashes,
    one_line,
    wait_for,
)

from fxh_cli.data import main


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_prepare_and_its_workers_then_the_rerun_resumes(sig, tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    args = ["prepare", *corpus_archives(tiny_corpus), "-o", out, "--quiet", "--shard-mb", "3", "--jobs", "2"]
    proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", *args], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "FXH_CRASH_AT": "task:1:stall"}, start_new_session=True)
    tasks = os.path.join(out, ".fxh-work", "tasks")
    wait_for(lambda: os.path.isdir(tasks) and os.listdir(tasks))  # a worker stalls after its first task
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert workers
    t = time.perf_counter()
    proc.send_signal(sig)  # to the parent alone, as `kill` and service managers do
    _, err = proc.communicate(timeout=30)
    assert time.perf_counter() - t < 10
    assert proc.returncode == 128 + sig
    assert one_line(err) == (f"fxh-data prepare: interrupted ({signal.Signals(sig).name}); "
                             "rerun the same command to resume")
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, "orphaned workers"
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    assert file_hashes(out) == file_hashes(prepared)


def test_sigterm_stops_validate_and_export(prepared, tmp_path):
    for args, point, hint in ((["validate", prepared, "--jobs", "1", "--quiet"], "check", ""),
                              (["export", prepared, "-o", str(tmp_path / "ff"), "--quiet"], "export",
                               "; rerun the same command to finish")):
        proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", *args], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "FXH_CRASH_AT": f"{point}:1:stall"}, start_new_session=True)
        time.sleep(0.05)
        wait_for(lambda proc=proc: proc.poll() is None and _stalled(proc.pid))
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 143 and one_line(err) == f"fxh-data {args[0]}: interrupted (SIGTERM){hint}"
    assert main(["export", prepared, "-o", str(tmp_path / "ff"), "--quiet"]) == 0  # resumes into its own folder


def _stalled(pid):
    """The process sleeps at its stall point (no CPU for a moment)."""
    p = psutil.Process(pid)
    a = p.cpu_times()
    time.sleep(0.3)
    b = p.cpu_times()
    return (b.user + b.system) - (a.user + a.system) < 0.01
