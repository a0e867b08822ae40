"""Streaming inference: audio in chunks of any size → (n, V, 3) float32 frames in raw units, each
emitted once, in order, as soon as its look-ahead has arrived; the total equals the offline frame
count round(N·fps/16000) (at least 1) for the same N samples.

The encoder runs on groups of ``chunk_s`` worth of output frames (C = max(1, ⌊chunk_s·fps⌋)),
each seen with ⌊context_s·fps⌋ frames of left context and ⌊lookahead_s·fps⌋ frames (L) of
look-ahead; the GRU carries its state from group to group, as ``predict_file`` carries it from
window to window. Group [s, s + C) is encoded once the audio reaches frame s + C + L + 1: one frame
past its view, so that the recording's end, which decides the frame count (and, upstream, how far
the last window reads), can no longer fall inside the view. Hence the latency: frame t's audio
ends at sample (t + 1)·16000/fps and the frame comes out of the ``feed`` that delivers at most
(C + L) frames more (``latency_s``: chunk + look-ahead, whole frames), plus the time to encode
and decode one group (``benchmarks/bench_stream.py`` measures it), plus the caller's own chunking.

The encoder is bidirectional: offline, every frame sees the whole window's future; here a frame
sees between L and L + C − 1 frames of it. With ``chunk_s`` = the offline ``window_s`` and
``lookahead_s`` = ``context_s`` = the offline ``context_s`` the views are the offline windows'
exactly, and with fixed ``Moments`` of the whole recording the output is ``predict_file``'s.

Standardisation: offline uses the whole utterance's mean and variance, which a stream does not
know. ``Moments`` keeps them running (count, mean and sum of squared deviations, float64, Chan et
al.'s pairwise update): each group is standardised with the moments of every sample from the
start of the stream to the end of its own view (so the output does not depend on how the caller
cuts the audio), and they converge to the offline ones as the recording goes on. With the fxh
alignment the last group's moments include the zero padding to the frames' own samples, as
offline. Pass ``moments=Moments.of(samples)`` to standardise as offline does.

Memory: the buffer holds the next group's view (context + chunk + look-ahead + one frame) and
``feed`` takes in only what the next group needs before encoding it, whatever the size of what it
is handed; ``stream_file`` reads the recording a block at a time and appends frames to the
``.npy`` as they come: flat memory whatever the length.

Torch is imported when a predictor is built: the command line reads the defaults without it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fxh_data.errors import UsageError
from fxh_data.prepare.normalize import SubjectStats, denormalise

if TYPE_CHECKING:
    from fxh_model.network.facexhubert import FaceXHuBERT

CHUNK_S = 1.0  # seconds of output frames per encoder pass
LOOKAHEAD_S = 0.5  # seconds of future audio each group's encoder view reaches past it
CONTEXT_S = 2.0  # seconds of past audio before each group in its encoder view
VARIANCE_EPS = 1e-7  # added to the variance before the square root, as facexhubert.standardise


@dataclass
class Moments:
    """Mean and variance of audio samples, kept running: ``count`` samples, their ``mean`` and
    ``m2`` (sum of squared deviations from the mean), float64."""

    count: int = 0
    mean: float = 0.0
    m2: float = 0.0

    @classmethod
    def of(cls, samples: np.ndarray) -> Moments:
        """The moments of (N,) samples at once (offline standardisation's)."""
        m = cls()
        m.add(samples)
        return m

    def add(self, samples: np.ndarray) -> None:
        """Take in (n,) more samples (Chan et al.'s update: exact, stable in float64)."""
        n = len(samples)
        if n == 0:
            return
        x = np.asarray(samples, np.float64)
        mean = float(x.mean())
        total = self.count + n
        delta = mean - self.mean
        self.m2 += float(np.square(x - mean).sum()) + delta * delta * self.count * n / total
        self.mean += delta * n / total
        self.count = total

    @property
    def var(self) -> float:
        """Population variance (numpy's ``var``, ddof 0); 0 before any sample."""
        return self.m2 / self.count if self.count else 0.0

    def standardise(self, samples: np.ndarray) -> np.ndarray:
        """(n,) samples → (n,) float32, zero mean and unit variance by these moments (in float64,
        as ``predict_file``)."""
        return ((np.asarray(samples, np.float64) - self.mean) / math.sqrt(self.var + VARIANCE_EPS)).astype(np.float32)


def whole_frames(seconds: float, fps: float) -> int:
    """The whole frames in ``seconds``, rounded down as predict_file turns window_s and context_s
    into frames, but to 1e-9 frame first: 1.16 s at 25 fps is 29 frames (int(1.16 * 25) is 28)."""
    return math.floor(round(seconds * fps, 9))


def _check_seconds(name: str, value: float, positive: bool) -> float:
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        bound = "above" if positive else "from"
        raise UsageError(f"{name} must be a finite number of seconds {bound} 0, not {value!r}")
    return float(value)


class StreamingPredictor:
    """Drive ``model`` (``fxh_model.checkpoint.load_run``, eval mode) with audio as it arrives.
    ``template``, ``stats``, ``condition``, ``emotion``, ``intensity``: as ``predict_file``;
    ``chunk_s``, ``lookahead_s``, ``context_s``: seconds (module docstring); ``moments``: fixed
    audio moments (``Moments.of`` the whole recording, as offline), or None for running ones.

    ``feed((n,) float32 16 kHz mono samples)`` returns the frames those samples made ready, and
    ``finish()`` the rest once the recording has ended: (n, V, 3) float32, raw units (BIWI mm),
    n possibly 0; a weights or parameters model's (n, C) (its template zeros (C,), ``stats`` None).
    Each call returns every frame it made ready: hand ``feed`` pieces of the recording, not all of
    it at once, to keep what it returns small."""

    def __init__(self, model: FaceXHuBERT, template: np.ndarray, stats: SubjectStats | None, condition: int,
                 emotion: int, intensity: int | None = None, chunk_s: float = CHUNK_S, lookahead_s: float = LOOKAHEAD_S,
                 context_s: float = CONTEXT_S, moments: Moments | None = None) -> None:
        import torch

        from fxh_model.modes import FXH
        from fxh_model.network.facexhubert import emotion_input, one_hot

        _check_seconds("chunk_s", chunk_s, positive=True)
        _check_seconds("lookahead_s", lookahead_s, positive=False)
        _check_seconds("context_s", context_s, positive=False)
        n_subjects, n_emotions = len(model.cfg.subjects), len(model.cfg.emotions)
        if not 0 <= condition < n_subjects:
            raise UsageError(f"condition {condition} is not a training subject's index (0 … {n_subjects - 1})")
        if not 0 <= emotion < n_emotions:
            raise UsageError(f"emotion {emotion} is not an emotion label's index (0 … {n_emotions - 1})")
        self.model, self.stats = model, stats
        fps = model.cfg.output_fps
        self.fps, self.spf = fps, model.samples_per_frame()
        self.chunk = max(1, whole_frames(chunk_s, fps))
        self.lookahead, self.context = whole_frames(lookahead_s, fps), whole_frames(context_s, fps)
        # the seconds as used: whole frames (a chunk at least one)
        self.chunk_s, self.lookahead_s, self.context_s = (n / fps for n in (self.chunk, self.lookahead, self.context))
        self.pad_to_frames = model.cfg.alignment == FXH
        self.device = device = next(model.parameters()).device
        self.cond = one_hot(condition, len(model.cfg.subjects)).to(device)
        self.emo = emotion_input(model.cfg.emotions, model.cfg.intensities, emotion, intensity).to(device)
        self.tmpl = torch.from_numpy(np.asarray(template, np.float32))[None].to(device)
        self.frame_shape = tuple(self.tmpl.shape[1:])  # (V, 3), or (C,) channels
        self.fixed = moments is not None
        self.moments = moments if moments is not None else Moments()
        self.received = 0  # samples fed (after finish: the padded or cut total)
        self.emitted = 0  # frames returned; the next group starts here
        self._buf = np.empty(0, np.float32)  # samples from absolute index _base on; _size of them valid
        self._base = self._size = 0
        self._counted = 0  # samples taken into the running moments
        self._state = None  # the GRU's, carried from group to group
        self._finished = False

    @property
    def latency_s(self) -> float:
        """The most audio, in seconds, that arrives after a frame's own audio before it is emitted:
        chunk + look-ahead, in whole frames (compute and the caller's chunking come on top)."""
        return (self.chunk + self.lookahead) / self.fps

    def ready_at(self, start: int) -> int:
        """Samples (from the stream's start) after which the group starting at frame ``start`` is
        encoded during ``feed``: its view plus one frame (module docstring)."""
        return int(round((start + self.chunk + self.lookahead + 1) * self.spf))

    def feed(self, samples: np.ndarray) -> np.ndarray:
        """Take (n,) 16 kHz mono samples (n ≥ 0, any float dtype, full scale ±1); return the
        (k, V, 3) float32 raw-unit frames now ready (k ≥ 0), those after the last returned."""
        if self._finished:
            raise ValueError("feed after finish: this stream has ended")
        x = np.asarray(samples, dtype=np.float32)
        if x.ndim != 1:
            raise ValueError(f"feed takes (n,) mono samples, not an array of shape {x.shape}")
        if not np.isfinite(x).all():
            raise UsageError("non-finite audio samples")
        out, pos = [], 0
        while pos < len(x):
            # only what the next group needs: the buffer stays one view whatever the piece's size
            take = min(len(x) - pos, max(1, self.ready_at(self.emitted) - self.received))
            self._append(x[pos:pos + take])
            pos += take
            if self.received >= self.ready_at(self.emitted):
                out.append(self._group(self.emitted + self.chunk, None))
        return self._stack(out)

    def finish(self) -> np.ndarray:
        """The recording has ended: return the frames not yet returned, (k, V, 3) float32 raw
        units, so that all returned make round(N·fps/16000) frames (at least 1) for N samples fed."""
        if self._finished:
            raise ValueError("finish called twice: this stream has ended")
        self._finished = True
        if self.received == 0:
            raise UsageError("no audio was fed: nothing to predict")
        frames = max(1, int(round(self.received / self.spf)))
        if self.pad_to_frames:  # the frames' own samples, padded or cut, as predict_file
            need = int(round(frames * self.spf))
            if need > self.received:
                self._append(np.zeros(need - self.received, np.float32))
            else:
                self._size -= self.received - need
                self.received = need
        out = []
        while self.emitted < frames:
            out.append(self._group(min(frames, self.emitted + self.chunk), frames))
        return self._stack(out)

    def frames(self, chunks: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
        """Feed ``chunks`` ((n,) arrays of any sizes), then finish; yield each non-empty result."""
        for chunk in chunks:
            frames = self.feed(chunk)
            if len(frames):
                yield frames
        frames = self.finish()
        if len(frames):
            yield frames

    def _append(self, x: np.ndarray) -> None:
        if self._size + len(x) > len(self._buf):
            grown = np.empty(max(2 * len(self._buf), self._size + len(x)), np.float32)
            grown[:self._size] = self._buf[:self._size]
            self._buf = grown
        self._buf[self._size:self._size + len(x)] = x
        self._size += len(x)
        self.received += len(x)

    def _group(self, stop: int, frames: int | None) -> np.ndarray:
        """Encode and decode frames [emitted, stop); ``frames``: the recording's frame count once
        it has ended, None while it streams."""
        import torch

        start = self.emitted
        lo = max(0, start - self.context)
        hi = stop + self.lookahead if frames is None else min(frames, stop + self.lookahead)
        # the last view reads to the recording's end, as predict_file's last window
        end = self.received if hi == frames else int(round(hi * self.spf))
        if not self.fixed and end > self._counted:
            self.moments.add(self._buf[self._counted - self._base:end - self._base])
            self._counted = end
        seg = self.moments.standardise(self._buf[int(round(lo * self.spf)) - self._base:end - self._base])
        with torch.no_grad():
            feats = self.model.features(torch.from_numpy(seg)[None].to(self.device), hi - lo)[:, start - lo:stop - lo]
            verts, self._state = self.model.decode(feats, self.cond, self.emo, self.tmpl, self._state)
        self.emitted = stop
        self._drop_before(int(round(max(0, stop - self.context) * self.spf)))
        out = verts[0].cpu().numpy()
        return out.astype(np.float32) if self.stats is None else denormalise(out, self.stats).astype(np.float32)

    def _drop_before(self, index: int) -> None:
        """Forget the samples before absolute ``index`` (no view needs them any more)."""
        gone = index - self._base
        if gone > 0:
            self._buf[:self._size - gone] = self._buf[gone:self._size]
            self._size -= gone
            self._base = index

    def _stack(self, groups: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(groups) if groups else np.empty((0, *self.frame_shape), np.float32)


def stream_frames(model: FaceXHuBERT, chunks: Iterable[np.ndarray], template: np.ndarray, stats: SubjectStats,
                  condition: int, emotion: int, **options) -> Iterator[np.ndarray]:
    """Yield the (n ≥ 1, V, 3) float32 raw-unit frames of audio arriving as ``chunks`` ((n,) 16 kHz
    mono float arrays of any sizes), as soon as each is ready; ``options``: ``StreamingPredictor``'s."""
    return StreamingPredictor(model, template, stats, condition, emotion, **options).frames(chunks)


def stream_file(model: FaceXHuBERT, audio_path: str, out: str, template: np.ndarray, stats: SubjectStats,
                condition: int, emotion: int, faces: np.ndarray | None = None, frame_format: str | None = None,
                intensity: int | None = None, chunk_s: float = CHUNK_S, lookahead_s: float = LOOKAHEAD_S,
                context_s: float = CONTEXT_S, progress: bool = False,
                on_frames: Callable[[np.ndarray], None] | None = None) -> dict:
    """``predict_file`` as a stream: the recording (a file in any format libsndfile reads; or,
    read once, ``files.STDIN`` or a pipe carrying wav; any rate and channel count) read a block
    at a time, averaged to mono and resampled to 16 kHz by one soxr
    stream, fed to a ``StreamingPredictor`` with running moments; the frames appended to ``out``
    (a (T, V, 3) float32 .npy, raw units, T as offline; a channel model's (T, C) and its channel sidecar, as
    ``predict_file``) as they come. The .npy is written under a
    temporary name (its header's frame count filled in at the end) and renamed when complete.
    Returns ``predict_file``'s record plus "stream": {"chunk_s", "lookahead_s", "context_s",
    "latency_s"}. ``on_frames``: called with each group of frames ((n, V, 3), or a channel model's
    (n, C)) once it is in the .npy (``fxh-predict --live-link`` sends them on)."""
    from fxh_data.errors import InputError
    from fxh_data.io.atomic import replacing
    from fxh_data.io.audio import open_audio_file
    from fxh_data.progress import bar
    from fxh_model.inference.files import (
        check_frames_folder,
        frames_folder,
        is_pipe,
        write_channels,
        write_frames,
        write_npy_header,
    )

    if frame_format:
        check_frames_folder(frames_folder(out))
    piped = is_pipe(audio_path)
    try:
        info, chunks = open_audio_file(audio_path)
    except InputError as exc:
        raise _pipe_hint(exc, piped) from None
    predictor = StreamingPredictor(model, template, stats, condition, emotion, intensity, chunk_s, lookahead_s,
                                   context_s)
    with replacing(out) as tmp:
        with open(tmp, "wb") as f, bar(desc="stream", unit="frame", disable=not progress) as shown:
            # numpy reserves room in the header for the first axis to grow: the final header fits in place
            write_npy_header(f, 0, predictor.frame_shape)
            begin = f.tell()
            for frames in predictor.frames(_hinting(chunks, piped)):
                f.write(frames.tobytes())
                shown.update(len(frames))
                if on_frames is not None:
                    on_frames(frames)
            written = predictor.emitted
            f.seek(0)
            write_npy_header(f, written, predictor.frame_shape)
            if f.tell() != begin:
                raise RuntimeError(f"{tmp}: the .npy header changed length when its frame count was written")
            f.flush()
            os.fsync(f.fileno())
        sidecar = None if model.cfg.motion is None else write_channels(out, model.cfg.motion)
    record = {"npy": out, "frames": written, "seconds": written / predictor.fps, "audio": {
        "sample_rate": info.sample_rate, "channels": info.channels, "samples": info.samples},
        "stream": {"chunk_s": predictor.chunk_s, "lookahead_s": predictor.lookahead_s,
                   "context_s": predictor.context_s, "latency_s": predictor.latency_s},
        **({} if sidecar is None else {"channels_file": sidecar})}
    if frame_format:
        record["frames_dir"] = write_frames(out, faces, frame_format)
    return record




def _pipe_hint(exc, piped: bool):
    """An InputError about the recording, with what reads from a pipe where it is one (``piped``,
    found before it was opened: libsndfile closes a standard input it failed on): libsndfile
    decodes wav from a pipe (it needs no seek), not flac."""
    from fxh_data.errors import InputError

    if not piped:
        return exc
    return InputError(exc.source, f"{exc.message} (from a pipe libsndfile reads wav, not flac: save it to a file)",
                      exc.reason)


def _hinting(chunks: Iterable[np.ndarray], piped: bool) -> Iterator[np.ndarray]:
    """``chunks``, an InputError in reading them raised as ``_pipe_hint`` says."""
    from fxh_data.errors import InputError

    try:
        yield from chunks
    except InputError as exc:
        raise _pipe_hint(exc, piped) from None
