"""Parity with the authors' released code (issue 11): the upstream alignment against an
independent implementation of their forward pass, the whole recording as the encoder's context,
and the choice of checkpoint."""

import copy
import dataclasses
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from kit import wav_bytes  # noqa: E402
from model_kit import TINY_ARGS  # noqa: E402

from fxh_cli.predict import main as predict_main  # noqa: E402
from fxh_cli.train import main as train_main  # noqa: E402
from fxh_model.checkpoint import load_checkpoint, load_run, save_checkpoint  # noqa: E402
from fxh_model.modes import ALIGNED, FULL, FXH, LAST, UPSTREAM  # noqa: E402
from fxh_model.network.encoder import DEFAULT_ENCODER, TINY  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig  # noqa: E402
from fxh_model.training.data import ConditionedSamples  # noqa: E402

SUBJECTS = ["A", "B", "C"]
VERTICES = 40
PARITY = 1e-5  # float32, the same operations in another order


def upstream_features(encoder, audio: torch.Tensor, frames: int) -> torch.Tensor:
    """The authors' input side, written out from docs/facts.md §9: (1, N) raw audio → (1, min(T, pairs),
    2D). The utterance standardised, HuBERT on the unpadded audio, the odd last frame dropped, at
    most 2T frames kept, consecutive pairs concatenated."""
    x = (audio - audio.mean()) / torch.sqrt(audio.var(unbiased=False) + 1e-7)
    h = encoder(x).last_hidden_state
    if h.shape[1] % 2:
        h = h[:, :-1]
    h = h[:, : 2 * frames]
    return h.reshape(1, h.shape[1] // 2, 2 * h.shape[2])


def upstream_decode(model, feats: torch.Tensor, subject: torch.Tensor, emotion: torch.Tensor,
                    template: torch.Tensor) -> torch.Tensor:
    """GRU, H ⊙ S ⊙ E, the output layer and the template, with the model's weights as matrices:
    (1, T, 2D) → (1, T, V, 3)."""
    h, _ = model.gru(feats)
    h = h * (subject @ model.obj_vector.weight.T) * (emotion @ model.emo_vector.weight.T)
    out = h @ model.fc.weight.T + model.fc.bias
    return out.reshape(1, out.shape[1], -1, 3) + template[:, None]


def conditioning(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.eye(len(SUBJECTS))[1:2], torch.eye(2)[1:], torch.randn(1, VERTICES, 3, generator=g)


def randomise_output(model) -> None:
    """Non-zero output weights, so that the outputs see the encoder and the decoder."""
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        model.fc.weight.copy_(torch.randn(model.fc.weight.shape, generator=g) * 0.05)
        model.fc.bias.copy_(torch.randn(model.fc.bias.shape, generator=g) * 0.05)


def parity(model, reference, frames: int, samples: int) -> float:
    """Max |fxh's upstream-aligned output − the independent one| over all T frames of ``samples``
    of random audio. Where the audio gives fewer than T pairs the reference repeats its last pair,
    the documented rule for the frames upstream does not output."""
    audio = torch.randn(1, samples, generator=torch.Generator().manual_seed(samples))
    cond = conditioning()
    with torch.no_grad():
        got = model(audio, frames, *cond)
        feats = upstream_features(reference.audio_encoder, audio, frames)
        pairs = feats.shape[1]
        full = torch.cat([feats, feats[:, -1:].expand(1, frames - pairs, -1)], 1)
        want = upstream_decode(reference, full, *cond)
        # the GRU is causal: upstream's own min(T, pairs) frames are the first of them
        assert (upstream_decode(reference, feats, *cond) - want[:, :pairs]).abs().max() <= PARITY
        assert model.covered_frames(samples, frames) == pairs
        fxh = copy.copy(model)  # the same weights, fxh's alignment
        fxh.cfg = dataclasses.replace(model.cfg, alignment=FXH)
        assert (fxh(audio, frames, *cond) - want).abs().max() > 100 * PARITY  # the alignment shows in the output
    assert got.shape == (1, frames, VERTICES, 3)
    return float((got - want).abs().max())


@pytest.mark.parametrize("samples", [20 * 640, 20 * 640 + 320, 20 * 640 + 1000, 720])
def test_upstream_alignment_matches_the_authors_forward_pass_on_the_tiny_encoder(samples, capsys):
    """640·T samples: 2T − 1 frames, T − 1 pairs, the last repeated; + 320: 2T frames, T pairs;
    + 1000: 2T + 3 frames, cropped to T pairs; 720 samples: the least that gives one pair."""
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=TINY, alignment=UPSTREAM), pretrained=False).eval()
    randomise_output(model)
    diff = parity(model, model, 20, samples)
    with capsys.disabled():
        print(f"\nupstream parity, tiny encoder, {samples} samples: max abs difference {diff:.3g}")
    assert diff <= PARITY


def test_upstream_alignment_matches_the_authors_forward_pass_with_hubert_base_architecture(capsys):
    """hubert-base's architecture with random weights (load_encoder's config_only: no download).
    (A released .pth loads with this alignment: test_model's released-layout test.)"""
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=DEFAULT_ENCODER, alignment=UPSTREAM),
                        pretrained=False).eval()
    assert model.audio_encoder.config.hidden_size == 768 and model.audio_encoder.config.num_hidden_layers == 12
    randomise_output(model)
    diff = parity(model, model, 16, 16 * 640)  # 0.64 s: 31 frames, the odd one dropped, 15 pairs and the last repeated
    with capsys.disabled():
        print(f"\nupstream parity, hubert-base architecture, {16 * 640} samples: max abs difference {diff:.3g}")
    assert diff <= PARITY


def test_upstream_alignment_needs_a_whole_rate_ratio_and_one_pair_of_audio():
    with pytest.raises(ValueError, match="30 fps"):
        FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=TINY, alignment=UPSTREAM, output_fps=30), pretrained=False)
    model = FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=TINY, alignment=UPSTREAM), pretrained=False)
    with pytest.raises(ValueError, match="at least 720 samples"):
        model.encode(torch.randn(1, 719), 1)


class OneRecording:
    """A dataset of one sample whose recording runs past its scan, as BIWI's ``_cut.wav`` does."""

    emotions = ["neutral", "expressive"]
    intensities: list[int] = []

    def __init__(self, frames: int, extra: int) -> None:
        rng = np.random.default_rng(0)
        self.recording = (0.3 * rng.standard_normal(frames * 640 + extra)).astype(np.float32)
        self.sample = SimpleNamespace(
            key="k", subject="A", emotion=0, intensity=None, vertices=np.zeros((frames, VERTICES, 3), np.float32),
            template=np.zeros((VERTICES, 3), np.float32), audio=self.recording[: frames * 640],
            audio_full=self.recording)

    def __getitem__(self, key: str):
        return self.sample


@pytest.mark.parametrize("alignment", [FXH, UPSTREAM])
def test_full_audio_context_encodes_the_whole_recording_and_keeps_the_first_T_frames(alignment):
    frames, extra = 12, 5000
    ds = OneRecording(frames, extra)
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(VERTICES, SUBJECTS, encoder=TINY, alignment=alignment), pretrained=False).eval()
    full = ConditionedSamples(ds, ["k"], SUBJECTS, FULL)[0]
    aligned = ConditionedSamples(ds, ["k"], SUBJECTS, ALIGNED)[0]
    assert np.array_equal(full.audio.numpy(), ds.recording)
    assert np.array_equal(aligned.audio.numpy(), ds.sample.audio)
    rec = torch.from_numpy(ds.recording)[None]
    with torch.no_grad():
        got = model.encode(full.audio[None], frames)
        if alignment == FXH:  # 40 samples of padding before the recording, as before the aligned samples
            x = (rec - rec.mean()) / torch.sqrt(rec.var(unbiased=False) + 1e-7)
            h = model.audio_encoder(torch.nn.functional.pad(x, (40, 0))).last_hidden_state[:, : 2 * frames]
            want = h.reshape(1, frames, -1)
        else:
            want = upstream_features(model.audio_encoder, rec, frames)
        assert want.shape == got.shape == (1, frames, 64)
        assert float((got - want).abs().max()) <= PARITY
        # what the encoder hears past the scan changes the features of the scan's own frames
        assert not torch.allclose(got, model.encode(aligned.audio[None], frames), atol=1e-4)
    assert model.covered_frames(full.audio.shape[-1], frames) == frames
    short = model.covered_frames(aligned.audio.shape[-1], frames)
    assert short == (frames if alignment == FXH else frames - 1)  # upstream trains on T − 1


def test_the_prepared_dataset_gives_the_whole_recording(prepared):
    """The reader's side of --audio-context full: the whole recording, the scan's samples first."""
    from fxh_data.dataset.reader import PreparedDataset

    ds = PreparedDataset(prepared)
    samples = [ds[k] for k in ds.keys()]
    for s in samples:
        assert np.array_equal(s.audio_full[: len(s.audio)], s.audio), s.key
    assert any(len(s.audio_full) > len(s.audio) for s in samples)  # the synthetic corpus' audio runs past its scans
    s = max(samples, key=lambda s: len(s.audio_full) - len(s.audio))
    item = ConditionedSamples(ds, [s.key], [s.subject], FULL)[0]
    assert np.array_equal(item.audio.numpy(), s.audio_full)


@pytest.fixture(scope="module")
def upstream_run(prepared, tmp_path_factory) -> str:
    """One epoch with the authors' alignment and context; then a second checkpoint that only
    last.json names (the same weights, stamped epoch 2), so that best and last differ."""
    run = str(tmp_path_factory.mktemp("upstream") / "run")
    assert train_main([prepared, "-o", run, "--epochs", "1", "--alignment", "upstream", "--audio-context", "full",
                       *TINY_ARGS]) == 0
    weights, _, _ = load_checkpoint(run)
    save_checkpoint(run, weights, {}, {"epoch": 2}, (LAST,))
    return run


def test_alignment_and_audio_context_are_kept_in_the_run_and_used_when_it_loads(upstream_run, prepared, capsys):
    cfg = json.load(open(os.path.join(upstream_run, "config.json")))
    assert cfg["model"]["alignment"] == UPSTREAM and cfg["train"]["audio_context"] == FULL
    assert load_run(upstream_run)[0].cfg.alignment == UPSTREAM  # fxh-eval loads it so
    assert load_run(upstream_run, alignment=FXH)[0].cfg.alignment == FXH
    capsys.readouterr()
    assert train_main([prepared, "-o", upstream_run, "--epochs", "3", "--resume", *TINY_ARGS]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--alignment upstream (not fxh), --audio-context full (not aligned)" in err


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("audio") / "half-second.wav"
    t = np.arange(8000) / 16000
    path.write_bytes(wav_bytes(0.3 * np.sin(2 * np.pi * 220 * t), 16000))
    return str(path)


def test_predict_picks_the_checkpoint_asked_for_and_says_which(upstream_run, recording, tmp_path, capsys):
    folders = {p: json.load(open(os.path.join(upstream_run, "checkpoints", f"{p}.json")))["folder"]
               for p in ("best", "last")}
    for extra, pointer, epoch in (([], "best", 1), (["--checkpoint", "best"], "best", 1),
                                  (["--checkpoint", "last"], "last", 2)):
        capsys.readouterr()
        assert predict_main([upstream_run, recording, "-o", str(tmp_path / f"{pointer}{len(extra)}.npy"), *extra]) == 0
        out = capsys.readouterr().out
        weights = os.path.join(upstream_run, "checkpoints", folders[pointer], "weights.safetensors")
        assert f"checkpoint {weights} (epoch {epoch})" in out and "alignment upstream" in out, out
    assert predict_main([upstream_run, recording, "-o", str(tmp_path / "fxh.npy"), "--alignment", "fxh"]) == 0
    assert "alignment fxh" in capsys.readouterr().out
    weights = os.path.join(upstream_run, "checkpoints", folders["last"], "weights.safetensors")
    assert predict_main([weights, recording, "-o", str(tmp_path / "x.npy"), "--checkpoint", "last"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a run directory" in err


def test_help_states_fxh_and_upstream_defaults(capsys):
    for main, words in ((train_main, ("default 100", "101 passes", "last epoch", "--checkpoint last")),
                        (predict_main, ("default neutral", "defaults to expressive", "default: best, else last"))):
        with pytest.raises(SystemExit):
            main(["--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert all(w in text for w in words), (main, words)
