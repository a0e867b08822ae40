"""fxh-train under torchrun: two processes on the CPU (gloo), one sample each per step, give the
weights and losses of one process at batch 2, and a DDP run stopped after epoch 1 and resumed
under DDP ends there too. Rank 0 alone writes the run. The encoder is the tiny one without
dropout or layerdrop and the GRU has one layer (no dropout): what two processes draw at random
differs from what one draws, so only a run without random draws can be compared exactly."""

import json
import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from fxh_model.checkpoint import load_checkpoint  # noqa: E402
from fxh_model.encoder import tiny_config  # noqa: E402
from fxh_model.train import TrainOptions, train  # noqa: E402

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


def torchrun(prepared: str, run: str, encoder: str, epochs: int, *extra: str) -> None:
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-train")
    args = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", exe, prepared,
            "-o", run, "--encoder", encoder, "--epochs", str(epochs), "--lr", "1e-3", "--freeze", "conv",
            "--gru-layers", "1", "--gru-hidden", "16", "--preset", "codetalker", "--device", "cpu", "--quiet", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # two processes on two cores
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_two_gloo_processes_equal_one_at_the_same_global_batch_and_resume(prepared, still_encoder, tmp_path):
    single = str(tmp_path / "single")
    train(prepared, single, TrainOptions(encoder=still_encoder, epochs=2, batch_size=2, **OPTS))
    ddp = str(tmp_path / "ddp")
    torchrun(prepared, ddp, still_encoder, 1)
    torchrun(prepared, ddp, still_encoder, 2, "--resume")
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
    # rank 0 alone wrote: one checkpoint per epoch, no other process's partial files
    names = sorted(os.listdir(os.path.join(ddp, "checkpoints")))
    assert names[0] == "best.json" and names[1].startswith("epoch-0002-") and names[2] == "last.json", names
    assert len(names) == 3
    assert not [n for n in os.listdir(ddp) if n.endswith(".partial")]
