"""Batched training is exact: for the same weights, each sample of a padded batch gets the outputs
it gets alone (the tiny encoder and hubert-base's architecture with random weights, both
alignments), a batch's gradient is the mean of its samples' gradients, and the batch order is the
seeded one, bucketed by length and shared out across ranks as documented."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from fxh_data.dataset.torch_dataset import BucketBatches, TorchDataset, pad_collate  # noqa: E402
from fxh_model.modes import FULL, FXH, UPSTREAM  # noqa: E402
from fxh_model.network.encoder import DEFAULT_ENCODER, TINY  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig  # noqa: E402
from fxh_model.training.data import ConditionedSamples, collate  # noqa: E402
from fxh_model.training.distributed import Distributed  # noqa: E402
from fxh_model.training.loss import output_losses  # noqa: E402
from fxh_model.training.trainer import Step, TrainOptions, open_dataset  # noqa: E402

SUBJECTS = ["A", "B", "C"]
VERTICES = 40
RTOL = 1e-5


def randomised(encoder: str, alignment: str = FXH, freeze: str = "paper") -> FaceXHuBERT:
    """A model in eval mode (no dropout, no SpecAugment) with random, non-zero output weights, so
    that the outputs see the encoder and the decoder."""
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=encoder, alignment=alignment, freeze=freeze),
                        pretrained=False).eval()
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        model.fc.weight.copy_(torch.randn(model.fc.weight.shape, generator=g) * 0.05)
        model.fc.bias.copy_(torch.randn(model.fc.bias.shape, generator=g) * 0.05)
    return model


def close(got: torch.Tensor, want: torch.Tensor) -> float:
    """max |got − want| relative to max |want|."""
    return float((got - want).abs().max() / want.abs().max())


def utterances(frames: list[int], extra: list[int]) -> list[torch.Tensor]:
    """Random 16 kHz audio: each utterance T·640 samples (25 fps) plus ``extra`` (a longer recording)."""
    g = torch.Generator().manual_seed(1)
    return [0.3 * torch.randn(t * 640 + e, generator=g) for t, e in zip(frames, extra, strict=True)]


def batch_against_alone(model: FaceXHuBERT, frames: list[int], extra: list[int]) -> float:
    audios = utterances(frames, extra)
    n = len(frames)
    g = torch.Generator().manual_seed(2)
    subject = torch.eye(len(SUBJECTS))[torch.arange(n) % len(SUBJECTS)]
    emotion = torch.eye(2)[torch.arange(n) % 2]
    template = torch.randn(n, VERTICES, 3, generator=g)
    with torch.no_grad():
        batched = model.forward_batch(audios, frames, subject, emotion, template)
        assert batched.shape == (n, max(frames), VERTICES, 3)
        worst = 0.0
        for b, (a, t) in enumerate(zip(audios, frames, strict=True)):
            alone = model(a[None], t, subject[b:b + 1], emotion[b:b + 1], template[b:b + 1])
            # relative to what the network adds to the template
            worst = max(worst, close(batched[b:b + 1, :t] - template[b], alone - template[b]))
    return worst


@pytest.mark.parametrize("alignment", [FXH, UPSTREAM])
def test_a_padded_batch_gives_each_sample_its_own_outputs_with_the_tiny_encoder(alignment):
    # different lengths and a whole recording past its scan: every kind of padding at once
    diff = batch_against_alone(randomised(TINY, alignment), [20, 9, 31, 20], [0, 333, 1000, 5000])
    assert diff <= RTOL, diff


def test_a_padded_batch_gives_each_sample_its_own_outputs_with_hubert_base_architecture():
    """hubert-base: GroupNorm over time after the first conv (so the front end runs per sample),
    12 layers of attention over the padded frames, the 128-wide positional convolution."""
    model = randomised(DEFAULT_ENCODER)
    assert model.audio_encoder.config.feat_extract_norm == "group"
    diff = batch_against_alone(model, [25, 40, 32], [0, 0, 700])  # 1 to 1.6 s
    print(f"\nhubert-base architecture, padded batch of 3 against each alone: max relative difference {diff:.2g}")
    assert diff <= RTOL, diff


def test_padding_is_what_makes_it_exact():
    """The same lengths batched naively (the waveforms zero-padded, no masks) differ: the test
    above can fail."""
    model = randomised(TINY)
    audios = utterances([9, 31], [0, 0])
    padded = torch.nn.utils.rnn.pad_sequence(audios, batch_first=True)
    with torch.no_grad():
        naive = model.encode(padded, 31)[0, :9]
        alone = model.encode(audios[0][None], 9)[0]
    assert close(naive, alone) > 100 * RTOL


def reference_losses(hidden, layer, template, target, covered) -> torch.Tensor:
    """What FaceXHuBERT computes: vertices = layer(hidden) + template, nn.HuberLoss on each sample's
    own covered frames."""
    vertices = layer(hidden).reshape(target.shape) + template[:, None]
    return torch.stack([torch.nn.HuberLoss()(vertices[b, :n], target[b, :n]) for b, n in enumerate(covered)])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_fused_output_loss_is_the_layer_then_each_samples_huber_loss(dtype):
    """``output_losses`` against the layer, the template and nn.HuberLoss per sample, values and
    the gradients of hidden states, weight and bias under unequal per-sample weights: errors on
    both sides of δ = 1, samples covering all, some and one of the padded frames; what lies past
    a sample's frames neither counts nor gets a gradient. Twice in a row (the workspace's
    buffers are lent again)."""
    g = torch.Generator().manual_seed(1)
    hidden = torch.randn(3, 7, 16, generator=g, dtype=dtype, requires_grad=True)
    layer = torch.nn.Linear(16, 3 * 5).to(dtype)
    template = torch.randn(3, 5, 3, generator=g, dtype=dtype)
    target = torch.randn(3, 7, 5, 3, generator=g, dtype=dtype) * 2 + template[:, None]
    covered, weights = [7, 4, 1], torch.tensor([0.3, -1.2, 2.0], dtype=dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    wrt = [hidden, layer.weight, layer.bias]
    want = reference_losses(hidden, layer, template, target, covered)
    residual = (layer(hidden).reshape(target.shape) + template[:, None] - target)
    assert bool(residual.abs().gt(1).any()) and bool(residual.abs().lt(1).any())
    want_grads = torch.autograd.grad((want * weights).sum(), wrt)
    for _ in range(2):
        got = output_losses(hidden, layer, template, target, covered)
        assert got.shape == (3,) and got.dtype == dtype
        assert torch.allclose(got, want, rtol=tol, atol=0)
        for a, b in zip(torch.autograd.grad((got * weights).sum(), wrt), want_grads, strict=True):
            assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.abs().max()))
    assert float(torch.autograd.grad(output_losses(hidden, layer, template, target, covered).sum(), hidden)[0][1, 4:]
                 .abs().max()) == 0  # past sample 1's frames
    poisoned = target.clone()
    poisoned[1, 4:] = float("nan")  # past sample 1's frames: ignored
    got = output_losses(hidden, layer, template, poisoned, covered)
    assert torch.allclose(got, want, rtol=tol, atol=0)
    for a, b in zip(torch.autograd.grad((got * weights).sum(), wrt), want_grads, strict=True):
        assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.abs().max()))


def test_the_fused_output_loss_without_a_bias_and_in_half_precision():
    """A layer without bias, and a layer in bfloat16 (no autocast): nn.Linear + nn.HuberLoss's
    values, to the precision of the products."""
    g = torch.Generator().manual_seed(4)
    hidden = torch.randn(2, 4, 8, generator=g)
    template = torch.randn(2, 5, 3, generator=g)
    target = torch.randn(2, 4, 5, 3, generator=g) + template[:, None]
    plain = torch.nn.Linear(8, 15, bias=False)
    assert torch.allclose(output_losses(hidden, plain, template, target, [4, 2]),
                          reference_losses(hidden, plain, template, target, [4, 2]), rtol=1e-5)
    half = torch.nn.Linear(8, 15).to(torch.bfloat16)
    got = output_losses(hidden.to(torch.bfloat16), half, template, target, [4, 2])
    vertices = half(hidden.to(torch.bfloat16)).float().reshape(target.shape) + template[:, None]
    want = torch.stack([torch.nn.HuberLoss()(vertices[b, :n], target[b, :n]) for b, n in enumerate([4, 2])])
    assert got.dtype == torch.float32 and torch.allclose(got, want, rtol=2e-2)


def test_the_fused_output_loss_runs_one_backward_and_says_so():
    hidden = torch.randn(1, 2, 4, requires_grad=True)
    loss = output_losses(hidden, torch.nn.Linear(4, 6), torch.zeros(1, 2, 3), torch.ones(1, 2, 2, 3), [2])
    loss.sum().backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="runs one backward"):
        loss.sum().backward()


def test_the_fused_output_loss_under_bf16_autocast_is_autocasts_layer_then_the_float32_loss():
    """Under autocast the products run in bfloat16 and the loss in float32, as autocast runs the
    layer and the float32 loss: the same values and gradients to bfloat16's rounding of the
    products."""
    g = torch.Generator().manual_seed(2)
    hidden = torch.randn(2, 5, 64, generator=g, requires_grad=True)
    layer = torch.nn.Linear(64, 3 * 40)
    with torch.no_grad():
        layer.weight.copy_(torch.randn(layer.weight.shape, generator=g) * 0.3)
        layer.bias.copy_(torch.randn(layer.bias.shape, generator=g) * 0.3)
    template = torch.randn(2, 40, 3, generator=g)
    target = torch.randn(2, 5, 40, 3, generator=g) + template[:, None]
    wrt = [hidden, layer.weight, layer.bias]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = output_losses(hidden, layer, template, target, [5, 3])
        vertices = layer(hidden).reshape(target.shape).float() + template[:, None]
    want = torch.stack([torch.nn.HuberLoss()(vertices[b, :n], target[b, :n]) for b, n in enumerate([5, 3])])
    exact = reference_losses(hidden, layer, template, target, [5, 3])
    assert got.dtype == torch.float32
    # bfloat16's products, as autocast's (the bias added in float32 here): as far from float32's
    # layer as autocast's is, and five times nearer autocast's than float32's
    deviation = float((got - exact).detach().abs().max())
    assert 1e-4 * float(exact.detach().max()) < deviation <= 1.5 * float((want - exact).detach().abs().max())
    assert float((got - want).detach().abs().max()) < 0.2 * deviation
    for a, b in zip(torch.autograd.grad(got.sum(), wrt), torch.autograd.grad(want.sum(), wrt), strict=True):
        assert a.dtype == torch.float32 and float((a - b).abs().max()) <= 2e-2 * float(b.abs().max())


def test_the_fused_output_loss_refuses_frames_and_shapes_it_has_not():
    hidden, layer = torch.zeros(2, 3, 4), torch.nn.Linear(4, 6)
    for covered in ([3], [3, 0], [3, 4], [2.5, 3], [True, 3]):
        with pytest.raises(ValueError, match="covered frames"):
            output_losses(hidden, layer, torch.zeros(2, 2, 3), torch.zeros(2, 3, 2, 3), covered)
    with pytest.raises(ValueError, match="covered frames"):  # an empty batch
        output_losses(torch.zeros(0, 3, 4), layer, torch.zeros(0, 2, 3), torch.zeros(0, 3, 2, 3), [])
    # (B, T, 3, V) for (B, T, V, 3); a template of 3 vertices for the layer's 2; a target of 2 frames
    shapes = (((2, 2, 3), (2, 3, 3, 2)), ((2, 3, 3), (2, 3, 3, 3)), ((2, 2, 3), (2, 2, 2, 3)))
    for template, target in ((torch.zeros(a), torch.zeros(b)) for a, b in shapes):
        with pytest.raises(ValueError, match="do not fit"):
            output_losses(hidden, layer, template, target, [3, 3])


def grads(step: Step, batch) -> dict[str, torch.Tensor]:
    step.model.zero_grad()
    step(batch).mean().backward()
    return {k: p.grad.clone() for k, p in step.model.named_parameters() if p.requires_grad}


@pytest.mark.parametrize("alignment", [FXH, UPSTREAM])
def test_a_batch_gradient_is_the_mean_of_its_samples_gradients(prepared, alignment):
    """Through the trainer's own data and step (ConditionedSamples, collate, the per-sample losses),
    every part trainable (the conv front end too), the whole recording as context."""
    ds = open_dataset(prepared)
    keys = ds.split("train")[:4]
    subjects = sorted({ds[k].subject for k in keys})
    items = [ConditionedSamples(ds, keys, subjects, FULL)[i] for i in range(4)]
    assert len({len(it.vertices) for it in items}) > 1 and len({len(it.audio) for it in items}) == 4
    opts = TrainOptions(encoder=TINY, freeze="none", alignment=alignment)
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(ds.manifest.vertices, subjects, encoder=TINY, freeze="none",
                                    alignment=alignment, emotions=ds.emotions, intensities=ds.intensities),
                        pretrained=False).eval()
    torch.nn.init.normal_(model.fc.weight, std=0.01)  # the zero init would leave the encoder without gradient
    step = Step(model, opts, Distributed(0, 1, torch.device("cpu")))
    together = grads(step, collate(items))
    alone = [grads(step, collate([it])) for it in items]
    assert together.keys() == alone[0].keys() and any("feature_extractor" in k for k in together)
    means = {k: sum(a[k] for a in alone) / len(alone) for k in together}
    # relative per tensor; a gradient that is zero but for rounding (attention's key bias: softmax
    # ignores it) against the largest of all
    floor = 1e-6 * max(float(m.abs().max()) for m in means.values())
    for k, g in together.items():
        assert float((g - means[k]).abs().max()) <= RTOL * max(float(means[k].abs().max()), floor), k
    first_conv = together["audio_encoder.feature_extractor.conv_layers.0.conv.weight"]
    assert float(together["fc.weight"].abs().max()) > 0 and float(first_conv.abs().max()) > 0


def test_batch_one_is_the_seeded_permutation():
    lengths = [5, 3, 9, 9, 1, 7, 2]
    s = BucketBatches(lengths, 1, seed=4)
    for epoch in (1, 2):
        s.set_epoch(epoch)
        want = torch.randperm(7, generator=torch.Generator().manual_seed(4 * 100_003 + epoch)).tolist()
        assert list(s) == [[i] for i in want] and s.weights() == [1.0] * 7 and len(s) == 7


def test_buckets_are_seeded_sorted_by_length_and_cover_the_epoch():
    rng = np.random.default_rng(0)
    lengths = rng.integers(1, 50, 100).tolist()
    s = BucketBatches(lengths, 4, seed=1)
    s.set_epoch(3)
    batches = list(s)
    assert len(batches) == len(s) == 25 and sorted(i for b in batches for i in b) == list(range(100))
    assert batches == list(s)  # deterministic
    s.set_epoch(4)
    assert batches != list(s)  # another epoch, another order
    s.set_epoch(3)
    # each run of 8 batches is cut from its 32 samples sorted by length: far less spread in a batch
    # than in batches drawn at random
    spread = [max(lengths[i] for i in b) - min(lengths[i] for i in b) for b in batches]
    unbucketed = [max(lengths[i] for i in b) - min(lengths[i] for i in b)
                  for b in np.array_split(rng.permutation(100), 25)]
    assert sum(spread) < sum(unbucketed) / 3


def test_ranks_share_each_global_batch_and_their_weights_give_its_mean():
    """World 3, batch 1 per rank: global batches of 3, the last of 1 (10 samples). A rank's share
    is every third sample; the weights make DDP's average of the ranks' means the batch's mean."""
    lengths = list(range(10))
    ranks = [BucketBatches(lengths, 1, seed=0, rank=r, world=3) for r in range(3)]
    for s in ranks:
        s.set_epoch(1)
    whole = ranks[0].global_batches()
    assert sorted(len(b) for b in whole) == [1, 3, 3, 3]
    shares = [list(s) for s in ranks]
    weights = [s.weights() for s in ranks]
    rng = np.random.default_rng(1)
    loss = rng.standard_normal(10)  # a per-sample loss
    for j, batch in enumerate(whole):
        for r in range(3):
            assert shares[r][j] == (batch[r::3] or batch[:1])  # a stand-in sample where the share is empty
        ddp = sum(weights[r][j] * loss[shares[r][j]].mean() for r in range(3)) / 3
        assert math.isclose(ddp, loss[batch].mean(), rel_tol=1e-12)
        if len(batch) == 1:
            assert weights[1][j] == weights[2][j] == 0.0


def test_the_dataset_gives_frames_intensity_and_either_audio_context_and_collates_them(prepared):
    from fxh_data.dataset.reader import PreparedDataset

    ds = PreparedDataset(prepared)
    aligned, full = TorchDataset(prepared, "train"), TorchDataset(prepared, "train", audio="full")
    assert aligned.frames() == [ds[k].vertices.shape[0] for k in aligned.keys]
    for i in range(len(aligned)):
        s, a, f = ds[aligned.keys[i]], aligned[i], full[i]
        assert a["frames"] == f["frames"] == s.vertices.shape[0]
        assert a["intensity"] == f["intensity"] == (-1 if s.intensity is None else s.intensity)
        assert np.array_equal(a["audio"].numpy(), s.audio) and np.array_equal(f["audio"].numpy(), s.audio_full)
    items = [full[i] for i in range(3)]
    batch = pad_collate(items)
    longest = max(len(it["audio"]) for it in items)
    assert batch.audio.shape == (3, longest) and batch.vertices.shape == (3, max(batch.frames.tolist()), 23370, 3)
    for it, audio, n, t in zip(items, batch.audios(), batch.samples.tolist(), batch.frames.tolist(), strict=True):
        assert torch.equal(audio, it["audio"]) and n == len(it["audio"])
        assert torch.equal(batch.vertices[items.index(it), :t], it["vertices"])
        assert not batch.vertices[items.index(it), t:].any() and not batch.audio[items.index(it), n:].any()  # zeros
    with pytest.raises(ValueError, match="unknown audio context"):
        TorchDataset(prepared, "train", audio="whole")
