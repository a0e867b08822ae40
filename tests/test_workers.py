"""The dataset sent to DataLoader workers: pickled to its folder and manifest, never the bytes of a
shard, so spawn and forkserver workers (macOS', Windows' and Python 3.14's default start methods)
start small and read exactly what the parent reads."""

import multiprocessing
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
psutil = pytest.importorskip("psutil")

import worker_probe  # noqa: E402
from conftest import corpus_archives  # noqa: E402
from kit import wait_for  # noqa: E402

from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_data.dataset.records import Manifest  # noqa: E402
from fxh_data.dataset.torch_dataset import TorchDataset  # noqa: E402

ARRAYS = ("vertices", "audio", "template")  # TorchDataset's tensors


def _size(folder: str, name: str) -> int:
    return os.path.getsize(os.path.join(folder, name))


def _shard_bytes(folder: str, manifest: Manifest) -> int:
    return sum(_size(folder, sh.name) for sh in manifest.shards)


class Tagged(PreparedDataset):
    """A user's dataset class: what it adds travels with it."""

    def __init__(self, folder: str, tag: str) -> None:
        super().__init__(folder)
        self.tag = tag


def test_a_pickled_dataset_is_its_manifest_not_its_shards(prepared):
    ds = Tagged(prepared, "mine")
    before = len(pickle.dumps(ds))
    read = [ds[k] for k in ds.keys()]  # maps every shard
    assert len(pickle.dumps(ds)) == before  # reading adds nothing to what is sent
    assert before <= _size(prepared, "manifest.json")  # ~28 kB here; shards ~40 MB, templates 3 MB
    assert _shard_bytes(prepared, ds.manifest) > 1000 * before and _size(prepared, "templates.npz") > 100 * before
    back = pickle.loads(pickle.dumps(ds))
    assert back.tag == "mine" and back.folder == ds.folder and back.manifest == ds.manifest and back._maps == {}
    for a in read:
        b = back[a.key]
        for field in ("vertices", "audio_full", "template"):
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), (a.key, field)
    assert np.array_equal(back.faces, ds.faces)


@pytest.fixture(scope="module")
def idle_rss() -> int:
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(worker_probe.idle_rss)


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_workers_started_by_spawn_or_forkserver_read_what_the_parent_reads(prepared, idle_rss, method):
    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} on this platform")
    td = TorchDataset(prepared)
    expected = [td[i] for i in range(len(td))]  # the parent maps every shard: what used to be copied to workers
    loader = torch.utils.data.DataLoader(td, batch_size=None, num_workers=2, multiprocessing_context=method,
                                         collate_fn=worker_probe.with_rss)
    got = list(loader)
    assert [g["key"] for g in got] == [e["key"] for e in expected]
    for g, e in zip(got, expected, strict=True):
        assert (g["subject"], g["emotion"]) == (e["subject"], e["emotion"])
        for name in ARRAYS:
            assert g[name].dtype == e[name].dtype and torch.equal(g[name], e[name]), (e["key"], name)
    # each worker's memory at its first sample, over a fresh process's: the templates and a sample
    # or two, far below the shards it would hold had the parent's mappings been pickled
    first: dict[int, int] = {}
    for g in got:
        first.setdefault(g["pid"], g["rss"])
    shards = _shard_bytes(prepared, td.data.manifest)
    assert len(first) == 2 and os.getpid() not in first
    grown = {pid: rss - idle_rss for pid, rss in first.items()}
    assert all(g < shards / 2 for g in grown.values()), (grown, shards)


def test_a_dataloader_worker_killed_mid_run_stops_training_in_one_line(prepared, tmp_path):
    """fxh-train --workers 1, its worker SIGKILLed (as the OOM killer would) while the run is in
    epoch 2's loop: one line naming the worker and the checkpoint kept, exit status 1."""
    import signal
    import subprocess
    import sys
    import time

    run = str(tmp_path / "run")
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    cmd = [exe, prepared, "-o", run, "--epochs", "2", "--workers", "1", "--encoder", "tiny", "--freeze", "all",
           "--gru-hidden", "16", "--preset", "codetalker", "--quiet"]
    # after epoch 1's checkpoint the trainer stalls, its persistent worker alive
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "FXH_CRASH_AT": "checkpoint:1:stall"})
    end = time.time() + 120
    while not os.path.exists(os.path.join(run, "checkpoints", "last.json")):
        assert proc.poll() is None and time.time() < end, proc.stderr.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    workers = psutil.Process(proc.pid).children()
    assert len(workers) == 1, workers
    os.kill(workers[0].pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    lines = err.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0] == (f"fxh-train: error: epoch 1: DataLoader worker (pid {workers[0].pid}) is killed by signal: "
                        "Killed. (killed, or out of memory): the checkpoint of epoch 1 is kept; rerun with --resume")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_die_with_their_parent_even_by_sigkill(tiny_corpus, tmp_path):
    out = str(tmp_path / "ds")
    proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", "prepare", *corpus_archives(tiny_corpus), "-o", out,
                             "--quiet", "--jobs", "2"], stderr=subprocess.DEVNULL,
                            env={**os.environ, "FXH_CRASH_AT": "task:1:stall"}, start_new_session=True)
    tasks = os.path.join(out, ".fxh-work", "tasks")
    wait_for(lambda: os.path.isdir(tasks) and os.listdir(tasks))
    workers = psutil.Process(proc.pid).children(recursive=True)
    proc.kill()  # the parent alone: no handler runs, nobody terminates the workers
    proc.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert workers and not alive, "orphaned workers"
