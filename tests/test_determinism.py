"""Training is deterministic with SpecAugment time masking on, as hubert-base trains
(``mask_time_prob`` 0.05; transformers draws the masks from numpy's global generator): two
identical runs give identical weights, and a run killed after a checkpoint and resumed gives the
uninterrupted run's weights. The encoder is a tiny random HuBERT with masking on, saved in
transformers' format and loaded as a local directory, as a real one would be."""

import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from fxh_model.checkpoint import load_checkpoint  # noqa: E402
from fxh_model.network.encoder import tiny_config  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402

OPTS = dict(lr=1e-3, freeze="conv", gru_hidden=16, preset="codetalker", progress=False)


@pytest.fixture(scope="module")
def masked_encoder(tmp_path_factory) -> str:
    cfg = tiny_config()
    cfg.mask_time_prob, cfg.mask_time_length, cfg.mask_time_min_masks = 0.5, 2, 1
    torch.manual_seed(0)
    folder = str(tmp_path_factory.mktemp("encoder") / "masked-tiny-hubert")
    transformers.HubertModel(cfg).save_pretrained(folder)
    return folder


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_the_masks_come_from_numpy_and_change_the_features(masked_encoder):
    enc = transformers.HubertModel.from_pretrained(masked_encoder).train()
    x = torch.from_numpy(np.random.default_rng(0).standard_normal((1, 8000)).astype(np.float32))
    outs = []
    for numpy_seed in (0, 0, 1):
        torch.manual_seed(0)  # dropout alike
        np.random.seed(numpy_seed)
        outs.append(enc(x).last_hidden_state)
    assert torch.equal(outs[0], outs[1]) and not torch.equal(outs[0], outs[2])


def test_two_identical_runs_with_masking_give_identical_weights(prepared, masked_encoder, tmp_path):
    weights = []
    for name in ("a", "b"):
        np.random.seed(12345 if name == "a" else 54321)  # whatever the caller's generators hold
        run = str(tmp_path / name)
        train(prepared, run, TrainOptions(encoder=masked_encoder, epochs=2, **OPTS))
        weights.append(load_checkpoint(run)[0])
    assert _same(*weights)


def test_a_run_with_masking_killed_and_resumed_has_the_uninterrupted_weights(prepared, masked_encoder, tmp_path):
    ref = str(tmp_path / "ref")
    train(prepared, ref, TrainOptions(encoder=masked_encoder, epochs=3, **OPTS))
    out = str(tmp_path / "killed")
    args = [os.path.join(os.path.dirname(sys.executable), "fxh-train"), prepared, "-o", out, "--encoder",
            masked_encoder, "--epochs", "3", "--lr", "1e-3", "--freeze", "conv", "--gru-hidden", "16", "--preset",
            "codetalker", "--quiet"]
    proc = subprocess.run(args, capture_output=True, start_new_session=True, timeout=300,
                          env={**os.environ, "FXH_CRASH_AT": "checkpoint:1"})  # SIGKILL after epoch 1's save
    assert proc.returncode == -9, proc.stderr
    subprocess.run(args + ["--resume"], check=True, capture_output=True, timeout=300)
    assert _same(load_checkpoint(ref)[0], load_checkpoint(out)[0])


def test_the_front_end_cache_changes_nothing_with_masking_on(prepared, masked_encoder, tmp_path):
    """The frozen conv front end's output kept per utterance (SpecAugment masks after it, in
    feature space, so the cache sits before the masking): 2 epochs at batch 2 with and without the
    cache give identical weights; so do two batched runs."""
    weights, held = [], []
    for name, cache, gib in (("cached", True, 4), ("again", True, 4), ("uncached", False, 4), ("bounded", True, 3e-6)):
        run = str(tmp_path / name)
        r = train(prepared, run, TrainOptions(encoder=masked_encoder, epochs=2, batch_size=2, front_end_cache=cache,
                                              front_end_cache_gb=gib, **OPTS))
        weights.append(load_checkpoint(run)[0])
        held.append(r["front_end_cache"])
    assert _same(weights[0], weights[1]) and _same(weights[0], weights[2]) and _same(weights[0], weights[3])
    assert held[0]["utterances"] == r["train"] and held[2] == {"utterances": 0, "bytes": 0}
    assert 0 < held[3]["utterances"] < r["train"] and held[3]["bytes"] <= 3e-6 * 2**30  # the rest recomputed


def test_the_front_end_cache_holds_each_utterance_once_and_is_refused_when_it_trains():
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig

    model = FaceXHuBERT(ModelConfig(10, ["A"], encoder="tiny", freeze="conv"), pretrained=False).train()
    model.cache_front_end()
    audio = [torch.randn(3200), torch.randn(4480)]
    first = model.front_end(audio, ["a", "b"])
    again = model.front_end([torch.zeros(3200), audio[1]], ["a", "b"])  # by key and length: "a" is not recomputed
    assert all(torch.equal(x, y) for x, y in zip(first, again, strict=True)) and len(model._front_cache) == 2
    assert torch.equal(model.front_end(audio[:1])[0], first[0])  # without keys: computed, and the same
    assert model.front_end_cached() == (2, sum(f.numel() * 4 for f in first))
    model.cache_front_end(max_bytes=first[0].numel() * 4)  # room for "a" alone
    model.front_end(audio, ["a", "b"])
    assert model.front_end_cached() == (1, first[0].numel() * 4)
    assert all(torch.equal(x, y) for x, y in zip(model.front_end(audio, ["a", "b"]), first, strict=True))
    trains = FaceXHuBERT(ModelConfig(10, ["A"], encoder="tiny", freeze="none"), pretrained=False)
    with pytest.raises(ValueError, match="front end trains"):
        trains.cache_front_end()
