"""fxh-train under torchrun: two processes on the CPU (gloo), one sample each per step, give the
weights and training losses of one process at batch 2, and the validation loss of one process
though each scores half the val split; a DDP run stopped after epoch 1 and resumed under DDP ends
there too. Rank 0 alone writes the run. The encoder is the tiny one without dropout or layerdrop
and the GRU has one layer (no dropout): what two processes draw at random differs from what one
draws, so only a run without random draws can be compared exactly."""

import glob
import json
import os
import re
import subprocess
import sys
import time

import pytest

from fxh_data.dataset.reader import PreparedDataset
from fxh_data.prepare.pipeline import PrepareOptions, prepare
from fxh_data.prepare.synth import SynthOptions, synth

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from fxh_model.checkpoint import load_checkpoint, read_pointer  # noqa: E402
from fxh_model.network.encoder import tiny_config  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402

TOL = 1e-5
OPTS = dict(lr=1e-3, freeze="conv", gru_layers=1, gru_hidden=16, preset="codetalker", progress=False)


@pytest.fixture(scope="module")
def still_encoder(tmp_path_factory) -> str:
    cfg = tiny_config()
    cfg.hidden_dropout = cfg.attention_dropout = cfg.activation_dropout = cfg.feat_proj_dropout = 0.0
    cfg.layerdrop = 0.0
    torch.manual_seed(0)
    folder = str(tmp_path_factory.mktemp("encoder") / "tiny-hubert-without-dropout")
    transformers.HubertModel(cfg).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def with_val(tmp_path_factory) -> str:
    """The codetalker preset's subjects F2, F3, M4 with sentences 41, 42 (train; F3's 42 is one
    BIWI lacks) and 73 (val): 5 training sequences, 3 to validate, odd counts for 2 processes."""
    root = tmp_path_factory.mktemp("with-val")
    synth(str(root / "corpus"), SynthOptions(subjects=("F2", "F3", "M4"), sentences=(41, 42, 73), seconds=0.3),
          progress=False)
    out = str(root / "ds")
    prepare(sorted(glob.glob(str(root / "corpus" / "*.tgz"))), out, PrepareOptions(progress=False))
    ds = PreparedDataset(out)
    assert (len(ds.split("train", "codetalker")), len(ds.split("val", "codetalker"))) == (5, 3)
    return out


def torchrun(prepared: str, run: str, encoder: str, epochs: int, *extra: str) -> None:
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    args = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", exe, prepared,
            "-o", run, "--encoder", encoder, "--epochs", str(epochs), "--lr", "1e-3", "--freeze", "conv",
            "--gru-layers", "1", "--gru-hidden", "16", "--preset", "codetalker", "--device", "cpu", "--quiet", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # two processes on two cores
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_two_gloo_processes_equal_one_at_the_same_global_batch_and_resume(with_val, still_encoder, tmp_path):
    single = str(tmp_path / "single")
    train(with_val, single, TrainOptions(encoder=still_encoder, epochs=2, batch_size=2, **OPTS))
    ddp = str(tmp_path / "ddp")
    torchrun(with_val, ddp, still_encoder, 1)
    torchrun(with_val, ddp, still_encoder, 2, "--resume")
    a, b = load_checkpoint(single)[0], load_checkpoint(ddp)[0]
    assert a.keys() == b.keys()
    assert float(a["fc.weight"].abs().max()) > 0  # trained away from its zero initialisation
    for k in a:
        # relative per tensor; attention's key bias, which gets only rounding as gradient (softmax
        # ignores it), stays within 1e-12 of zero in both and is held to 1e-9
        atol = TOL * max(float(a[k].abs().max()), 1e-4)
        assert torch.allclose(a[k], b[k], rtol=TOL, atol=atol), (k, float((a[k] - b[k]).abs().max()))
    rows_a = [json.loads(x) for x in open(os.path.join(single, "metrics.jsonl"))]
    rows_b = [json.loads(x) for x in open(os.path.join(ddp, "metrics.jsonl"))]
    assert [r["epoch"] for r in rows_b] == [1, 2]
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert abs(ra["train_loss"] - rb["train_loss"]) <= TOL * ra["train_loss"]
        # the 3 val sequences scored 2 by rank 0 and 1 by rank 1, summed: the single process's mean
        assert ra["val_loss"] > 0 and abs(ra["val_loss"] - rb["val_loss"]) <= TOL * ra["val_loss"]
    # rank 0 alone wrote: the last checkpoint and the best (by the summed val loss), no other
    # process's partial files
    best = min(rows_a, key=lambda r: r["val_loss"])["epoch"]
    assert read_pointer(ddp, "best")["epoch"] == best
    names = sorted(os.listdir(os.path.join(ddp, "checkpoints")))
    folders = sorted(f"epoch-{e:04d}-" for e in {best, 2})
    assert [n[:len("epoch-0000-")] if n.startswith("epoch-") else n for n in names] == \
        ["best.json", *folders, "last.json"], names
    assert not [n for n in os.listdir(ddp) if n.endswith(".partial")]


def test_each_rank_validates_every_world_th_sample_and_the_shares_partition_the_split():
    from fxh_model.training.distributed import Distributed

    keys = [f"S_{i}" for i in range(7)]
    shares = [Distributed(rank, 3, torch.device("cpu")).share(keys) for rank in range(3)]
    assert shares == [["S_0", "S_3", "S_6"], ["S_1", "S_4"], ["S_2", "S_5"]]
    assert Distributed(0, 1, torch.device("cpu")).share(keys) == keys  # one process: all, in order


def test_a_torchrun_process_killed_mid_run_is_one_line_on_rank_0(with_val, still_encoder, tmp_path):
    """Rank 1 killed (SIGKILL) once rank 0 has saved epoch 1: rank 0's next collective loses its
    peer, and rank 0 says so in one line (exit 1), its checkpoint kept, instead of gloo's
    traceback. torchrun's own report of the failed run is torchrun's; each rank's stderr is read
    from torchrun's log folder. The agent looks at its processes every 5 s, so rank 0 reaches its
    collective (milliseconds) long before the agent would stop it."""
    psutil = pytest.importorskip("psutil")
    run, logs = str(tmp_path / "run"), str(tmp_path / "logs")
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    args = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
            "--monitor-interval", "5", "--log-dir", logs, "--redirects", "3", exe, with_val, "-o", run,
            "--encoder", still_encoder, "--epochs", "200", "--lr", "1e-3", "--freeze", "conv", "--gru-layers", "1",
            "--gru-hidden", "16", "--preset", "codetalker", "--device", "cpu", "--quiet"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        pointer = os.path.join(run, "checkpoints", "last.json")
        deadline = time.monotonic() + 240
        while not os.path.exists(pointer) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert os.path.exists(pointer), "rank 0 saved no checkpoint"
        ranks = {p.environ().get("RANK"): p for p in psutil.Process(proc.pid).children(recursive=True)
                 if p.environ().get("LOCAL_RANK") is not None}
        ranks["1"].kill()
        proc.communicate(timeout=120)
    finally:
        proc.kill()
    stderr = glob.glob(os.path.join(logs, "**", "0", "stderr.log"), recursive=True)
    text = open(stderr[0]).read()
    # torch's own C++ warnings (DDP's note on find_unused_parameters, "[rank0]:[W…]") aside
    lines = [line for line in text.strip().splitlines() if not line.startswith("[rank0]:[W")]
    assert len(lines) == 1, lines
    assert re.fullmatch(r"fxh-train: error: epoch \d+: another process of this torchrun run was lost \(.+\): the "
                        r"checkpoint of epoch \d+ is kept; rerun the same torchrun command with --resume", lines[0])
    assert "Traceback" not in text
    assert read_pointer(run, "last")["epoch"] >= 1
