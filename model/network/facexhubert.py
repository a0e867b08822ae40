"""The FaceXHuBERT model (paper and released code): HuBERT encoder + GRU decoder.

audio (N,) 16 kHz → standardise → HuBERT (50 fps, 768-d) → input representation adjustment to
the output rate (paper A.2) → GRU (2 × 256, dropout 0.3) → H ⊙ S ⊙ E (subject and emotion
one-hot embeddings, no bias) → Linear(256, 3V), zero-initialised → + subject template.

A model of a weights or parameters dataset (``ModelConfig.motion``: its representation) has the
output layer Linear(256, C), one output per channel, and the template zeros(C): it predicts the
(T, C) motion itself.

HuBERT's conv front end yields floor((N − 400) / 320) + 1 frames, so the 640·T samples of T
frames at 25 fps alone give 2T − 1. Two alignments (``ModelConfig.alignment``):

- ``fxh`` (models trained by fxh): no frame is lost. The audio is padded by 40 samples at each
  end, which gives exactly 2T frames, pair t centred on output frame t (sample 640t + 320). At
  other rates (VOCASET's 30 fps: ⌊T·16000/30⌋ samples) the padding gives at least ⌈50/fps·T⌉
  encoder frames, interpolated to ⌈50/fps⌉·T (paper A.2). Audio past the frames' own samples
  (a whole recording as context) replaces right padding; the left padding stays, so the
  centring does not move.
- ``upstream`` (the authors' code and their released weights): no padding. Of the L encoder
  frames the odd last one is dropped, consecutive pairs (2t, 2t + 1) are concatenated (pair t
  centred on sample 640t + 360) and the first T pairs taken. When the audio gives fewer than T
  pairs (exactly 640·T samples give T − 1) the last pair is repeated for the missing frames, so
  the output always has T frames; frames 0 … pairs − 1 equal upstream's, which outputs only
  min(T, pairs) frames and crops the scan to them (``covered_frames``: training trains on those
  alone, as upstream does). Integer rate ratios only (BIWI's 25 fps), as upstream.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from fxh_data.corpora import BIWI_EMOTIONS
from fxh_data.errors import UsageError
from fxh_data.prepare.align import SAMPLE_RATE
from fxh_model.modes import ALIGNMENTS, FRONT_END_CACHE_BYTES, FXH, UPSTREAM
from fxh_model.network.encoder import DEFAULT_ENCODER, freeze, load_encoder

CONV_STRIDE = 320  # product of the conv front end's strides
CONV_FIELD = 400  # its receptive field
ENCODER_FPS = SAMPLE_RATE / CONV_STRIDE  # 50


@dataclass
class ModelConfig:
    n_vertices: int
    subjects: list[str]  # training subjects: the conditioning one-hot's order
    encoder: str = DEFAULT_ENCODER
    freeze: str = "paper"
    gru_layers: int = 2
    gru_hidden: int = 256
    dropout: float = 0.3
    output_fps: float = 25.0
    encoder_config: dict | None = None  # the encoder's HubertConfig, filled in when built
    alignment: str = FXH  # fxh or upstream (module docstring); configs written before it are fxh's
    # The dataset's emotion vocabulary and intensities: the emotion input's order (configs written
    # before them are BIWI's: neutral, expressive; no intensities).
    emotions: list[str] = field(default_factory=lambda: list(BIWI_EMOTIONS))
    intensities: list[int] = field(default_factory=list)
    # A weights or parameters model: the dataset's Representation as JSON (``Representation.to_json``);
    # None for vertices (left out of the JSON: a vertex model's config is what it was before)
    motion: dict | None = None

    def to_json(self) -> dict:
        out = asdict(self)
        if self.motion is None:
            del out["motion"]
        return out

    @property
    def width(self) -> int:
        """The output layer's outputs: 3V, or C channels of ``motion``."""
        return 3 * self.n_vertices if self.motion is None else len(self.motion["channels"])

    @property
    def channels(self) -> list[str] | None:
        """The C channel names of a weights or parameters model, in its output's order; None for vertices."""
        return None if self.motion is None else list(self.motion["channels"])


def standardise(audio: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit variance per utterance (the Wav2Vec2 feature extractor's do_normalize)."""
    mean = audio.mean(-1, keepdim=True)
    var = audio.var(-1, unbiased=False, keepdim=True)
    return (audio - mean) / torch.sqrt(var + 1e-7)


def encoder_frames(n_samples: int) -> int:
    """HuBERT frames for n samples (docs/facts.md §4); 0 below one receptive field."""
    return 0 if n_samples < CONV_FIELD else (n_samples - CONV_FIELD) // CONV_STRIDE + 1


def padding_for(n: int, frames: int, ratio: float) -> tuple[int, int]:
    """(left, right) zero padding so that n samples covering ``frames`` output frames give at
    least ceil(ratio·frames) encoder frames (exactly ratio·frames when the ratio is an integer)."""
    want = math.ceil(ratio * frames)
    need = max(0, CONV_STRIDE * (want - 1) + CONV_FIELD - n)
    return need // 2, need - need // 2


def adjust(features: torch.Tensor, frames: int, ratio: float) -> torch.Tensor:
    """Paper A.2: (B, L, D) encoder features → (B, T, ceil(ratio)·D). For an integer ratio and
    L = ratio·T this is a plain reshape (consecutive frames concatenated); otherwise the features
    are first linearly interpolated to ceil(ratio)·T frames."""
    k = math.ceil(ratio)
    b, length, d = features.shape
    if length != k * frames:
        features = nn.functional.interpolate(features.transpose(1, 2), size=k * frames, mode="linear",
                                             align_corners=True).transpose(1, 2)
    return features.reshape(b, frames, k * d)


class FaceXHuBERT(nn.Module):
    def __init__(self, cfg: ModelConfig, pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.ratio = ENCODER_FPS / cfg.output_fps  # 2 for BIWI's 25 fps
        if cfg.alignment not in ALIGNMENTS:
            raise UsageError(f"unknown alignment {cfg.alignment!r}; choose one of {', '.join(ALIGNMENTS)}")
        if cfg.alignment == UPSTREAM and self.ratio != int(self.ratio):
            raise UsageError(f"the upstream alignment pairs whole encoder frames: it needs {ENCODER_FPS:g} fps to be a "
                             f"whole multiple of the output rate, not {cfg.output_fps:g} fps; use the fxh alignment")
        if cfg.encoder_config is not None and not pretrained:  # rebuilt from a checkpoint: no download
            from transformers import HubertConfig, HubertModel

            self.audio_encoder = HubertModel(HubertConfig.from_dict(cfg.encoder_config))
        else:
            self.audio_encoder = load_encoder(cfg.encoder, config_only=not pretrained)
            cfg.encoder_config = self.audio_encoder.config.to_dict()
        freeze(self.audio_encoder, cfg.freeze)
        hidden = self.audio_encoder.config.hidden_size
        k = math.ceil(self.ratio)
        self.gru = nn.GRU(hidden * k, cfg.gru_hidden, cfg.gru_layers, batch_first=True,
                          dropout=cfg.dropout if cfg.gru_layers > 1 else 0.0)
        self.obj_vector = nn.Linear(len(cfg.subjects), cfg.gru_hidden, bias=False)
        self.emo_vector = nn.Linear(len(cfg.emotions) + len(cfg.intensities), cfg.gru_hidden, bias=False)
        self.fc = nn.Linear(cfg.gru_hidden, cfg.width)
        nn.init.zeros_(self.fc.weight)
        nn.init.zeros_(self.fc.bias)
        self._front_cache: dict[tuple[str, int], torch.Tensor] | None = None
        self._front_cache_bytes, self._front_cache_limit = 0, 0

    def samples_per_frame(self) -> float:
        return SAMPLE_RATE / self.cfg.output_fps

    def frame_samples(self, frames: int) -> int:
        """The samples ``frames`` output frames own: floor(T·16000/fps) (T·640 at 25 fps)."""
        return int(frames * SAMPLE_RATE / self.cfg.output_fps)

    def encode(self, audio: torch.Tensor, frames: int) -> torch.Tensor:
        """(B, N) raw 16 kHz audio → (B, T, ceil(ratio)·D) decoder input for ``frames`` = T. N is
        the frames' own samples, or more: a whole recording whose first samples the frames own."""
        return self.features(standardise(audio), frames)

    def features(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        """Like ``encode`` for (B, N) audio already standardised (a window of a long recording), per
        ``cfg.alignment`` (module docstring)."""
        hidden = self.hidden([self._aligned(row, frames) for row in x])
        return torch.stack([self._adjusted(h, frames) for h in hidden])

    def encode_batch(self, audios: list[torch.Tensor], frames: list[int],
                     keys: list[str] | None = None) -> torch.Tensor:
        """B utterances of their own lengths, raw 16 kHz audio (N_b,) float32 for T_b = ``frames[b]``
        output frames each (see ``encode``) → decoder input (B, max T_b, ceil(ratio)·D) float32, zero
        past each T_b. Each sample's features are those of ``encode`` on it alone, to float
        tolerance (``hidden``). ``keys`` name the utterances for the front end's cache."""
        xs = [self._aligned(standardise(a), t) for a, t in zip(audios, frames, strict=True)]
        feats = [self._adjusted(h, t) for h, t in zip(self.hidden(xs, keys), frames, strict=True)]
        return nn.utils.rnn.pad_sequence(feats, batch_first=True)

    def _aligned(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        """A standardised (N,) utterance of ``frames`` output frames as the encoder takes it. fxh
        alignment: padded so that the frames come out centred (``padding_for``; samples past the
        frames' own, the rest of a recording, stand in for right padding). Upstream: as it is."""
        n = x.shape[-1]
        if self.cfg.alignment == UPSTREAM:
            least = CONV_FIELD + CONV_STRIDE * (int(self.ratio) - 1)  # the samples that give k encoder frames
            if n < least:
                raise UsageError(f"the upstream alignment needs at least {least} samples "
                                 f"({least / SAMPLE_RATE * 1000:g} ms) of audio for one output frame; got {n}")
            return x
        own = min(n, self.frame_samples(frames))
        left, right = padding_for(own, frames, self.ratio)
        return nn.functional.pad(x, (left, max(0, right - (n - own))))

    def _adjusted(self, h: torch.Tensor, frames: int) -> torch.Tensor:
        """(L, D) encoder states of one utterance → (T, ceil(ratio)·D) decoder input. fxh: the first
        ceil(ratio·T) states, adjusted (``adjust``). Upstream: the odd last state dropped,
        consecutive pairs concatenated, the first T pairs, the last repeated for frames the audio
        does not reach."""
        if self.cfg.alignment == FXH:
            return adjust(h[None, : math.ceil(self.ratio * frames)], frames, self.ratio)[0]
        k = int(self.ratio)
        length, d = h.shape
        pairs = h[: k * min(length // k, frames)].reshape(-1, k * d)
        return torch.cat([pairs, pairs[-1:].expand(frames - pairs.shape[0], k * d)])

    def hidden(self, xs: list[torch.Tensor], keys: list[str] | None = None) -> list[torch.Tensor]:
        """The encoder's last hidden states (L_b, D) float32 of each (N_b,) waveform, L_b =
        ``encoder_frames(N_b)``. The conv front end runs per utterance (its first layer's GroupNorm
        spans the whole utterance: zero-padding a waveform would change every feature), the rest
        batched over the front end's zero-padded output with an attention mask: transformers
        zeroes padded frames before the positional convolution (so real frames see the zeros an
        utterance alone is padded with) and masks them as keys; SpecAugment's spans are drawn
        within each utterance's own frames (transformers' forward would draw them over the padded
        length)."""
        enc = self.audio_encoder
        convs = self.front_end(xs, keys)
        lengths = [c.shape[0] for c in convs]
        mask = None
        if len(convs) == 1:
            extract = convs[0][None]
        else:
            extract = nn.utils.rnn.pad_sequence(convs, batch_first=True)
            if len(set(lengths)) > 1:
                mask = torch.arange(extract.shape[1], device=extract.device)[None] < torch.tensor(
                    lengths, device=extract.device)[:, None]
        h = enc.feature_projection(extract)
        h = enc._mask_hidden_states(h, attention_mask=mask)
        h = enc.encoder(h, attention_mask=mask).last_hidden_state
        return [h[b, :n] for b, n in enumerate(lengths)]

    def front_end(self, xs: list[torch.Tensor], keys: list[str] | None = None) -> list[torch.Tensor]:
        """The conv front end's output (L_b, C) float32 of each (N_b,) waveform, each run alone (as at
        batch 1: a convolution over a batch rounds differently, so an utterance's output would
        depend on what it was batched with); with the cache on (``cache_front_end``) and ``keys``
        given, each utterance's is computed once and kept while the cache has room."""
        cache = self._front_cache if keys is not None else None
        out = []
        for i, x in enumerate(xs):
            key = None if cache is None else (keys[i], x.shape[-1])
            conv = None if key is None else cache.get(key)
            if conv is None:
                conv = self.audio_encoder.feature_extractor(x[None])[0].t().contiguous()
                size = conv.numel() * conv.element_size()
                if key is not None and self._front_cache_bytes + size <= self._front_cache_limit:
                    cache[key] = conv
                    self._front_cache_bytes += size
            out.append(conv)
        return out

    def cache_front_end(self, on: bool = True, max_bytes: int = FRONT_END_CACHE_BYTES) -> None:
        """Keep each utterance's conv front-end output (by key and length), for as long as the front
        end is frozen: it has no dropout and its GroupNorm keeps no running statistics, so the
        output of the same utterance never changes. At most ``max_bytes`` are kept (hubert-base's
        output is 512 float32 a frame, 100 kB a second of audio); utterances past that are
        computed each time, with the same result. Refused when the front end trains."""
        if on and any(p.requires_grad for p in self.audio_encoder.feature_extractor.parameters()):
            raise ValueError("the conv front end trains (--freeze none): its output cannot be cached")
        self._front_cache = {} if on else None
        self._front_cache_bytes, self._front_cache_limit = 0, max_bytes

    def front_end_cached(self) -> tuple[int, int]:
        """(utterances, bytes) the front end's cache holds."""
        return len(self._front_cache or {}), self._front_cache_bytes

    def covered_frames(self, n_samples: int, frames: int) -> int:
        """How many of the ``frames`` output frames the audio (``n_samples``) reaches: all with the
        fxh alignment; with upstream's min(T, pairs) (T − 1 for exactly 640·T samples)."""
        if self.cfg.alignment == FXH:
            return frames
        return min(frames, encoder_frames(n_samples) // int(self.ratio))

    def decode(self, features: torch.Tensor, subject: torch.Tensor, emotion: torch.Tensor,
               template: torch.Tensor, state: torch.Tensor | None = None,
               lengths: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """features (B, T, F); subject (B, n_subjects) one-hot and emotion (B, n_emotions + n_intensities)
        (``emotion_input``); template (B, V, 3), or (B, C) zeros for a channel model; ``lengths`` (B,)
        int64, each sample's real frames, zero-padded after them (``decode_hidden``). Returns vertices
        (B, T, V, 3), or the motion (B, T, C) (past a sample's length: meaningless) and the GRU state
        (to continue a long recording; None when the lengths differ)."""
        h, state = self.decode_hidden(features, subject, emotion, state, lengths)
        out = self.fc(h).reshape(h.shape[0], h.shape[1], *template.shape[1:])
        return out + template[:, None], state

    def decode_hidden(self, features: torch.Tensor, subject: torch.Tensor, emotion: torch.Tensor,
                      state: torch.Tensor | None = None,
                      lengths: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``decode`` up to the output layer: the conditioned GRU states (B, T, gru_hidden) that
        ``fc`` maps to vertices less the template (training scores them with the layer fused into
        the loss: ``fxh_model.training.loss``), and the GRU state. The GRU is causal and a sample's padding
        comes after its frames, so the padded batch runs as it is (a packed sequence gives the same
        outputs, ~1.5× slower on the CPU): padding never reaches a real frame. Only the state after
        the last frame would be the padding's, so with ``lengths`` that differ none is returned."""
        h, state = self.gru(features, state)
        if lengths is not None and bool((lengths != features.shape[1]).any()):
            state = None
        return h * self.obj_vector(subject)[:, None] * self.emo_vector(emotion)[:, None], state

    def forward(self, audio: torch.Tensor, frames: int, subject: torch.Tensor, emotion: torch.Tensor,
                template: torch.Tensor) -> torch.Tensor:
        """(B, N) raw 16 kHz audio (see ``encode``) → (B, T, V, 3) vertices, normalised units (a channel
        model: (B, T, C))."""
        return self.decode(self.encode(audio, frames), subject, emotion, template)[0]

    def forward_batch(self, audios: list[torch.Tensor], frames: list[int], subject: torch.Tensor,
                      emotion: torch.Tensor, template: torch.Tensor, keys: list[str] | None = None) -> torch.Tensor:
        """B utterances of their own lengths (``encode_batch``) → (B, max T_b, V, 3) vertices (or C channels),
        normalised units; sample b's first T_b frames are those of ``forward`` on it alone."""
        lengths = torch.tensor(frames, dtype=torch.int64)
        return self.decode(self.encode_batch(audios, frames, keys), subject, emotion, template, lengths=lengths)[0]


def trainable_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def one_hot(index: int, n: int) -> torch.Tensor:
    v = torch.zeros(1, n)
    v[0, index] = 1.0
    return v


def emotion_input(emotions: list[str], intensities: list[int], emotion: int, intensity: int | None) -> torch.Tensor:
    """(1, len(emotions) + len(intensities)): the one-hot of ``emotion`` (an index into
    ``emotions``), then that of ``intensity`` (one of ``intensities``; all zeros for None). BIWI's
    is FaceXHuBERT's (1, 2) one-hot."""
    v = torch.zeros(1, len(emotions) + len(intensities))
    v[0, emotion] = 1.0
    if intensity is not None:
        v[0, len(emotions) + intensities.index(intensity)] = 1.0
    return v

