"""Audio decoding: wav / flac of any rate, sample width and channel count → 16 kHz mono float32.

libsndfile (soundfile) decodes; soxr resamples (its 'VHQ' setting). The channels are averaged.
Everything streams: blocks of at most ``_BLOCK_SAMPLES`` samples are decoded, averaged and fed to
one continuous soxr stream, whose output is bit-identical to ``soxr.resample`` over the whole
signal. Written out as they come (as stage 1 stages them), the chunks cost the encoded input plus
a block of memory, whatever the length or the rate; ``decode_audio`` holds its 16 kHz result.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from fxh_data.errors import InputError
from fxh_data.prepare.align import SAMPLE_RATE

MIN_SAMPLES = 400  # HuBERT's conv front end needs at least one 400-sample window (docs/facts.md §4)
# Sample rates accepted, in Hz: telephone speech is 8 kHz, studio audio at most 384 kHz (768 kHz
# converters exist). Outside this a rate is a damaged header, and a costly one: a 90 KB file
# claiming 10 Hz would resample to 1600 times as many samples.
MIN_RATE, MAX_RATE = 1_000, 768_000
_BLOCK_SAMPLES = 1 << 16  # samples (over all channels) decoded at a time: 512 KiB of float64


@dataclass
class AudioInfo:
    sample_rate: int  # Hz, as stored
    channels: int
    samples: int  # per channel, as stored (counted as the stream is read)
    subtype: str  # e.g. 'PCM_16', 'FLOAT'


class _ViewFile:
    """A read-only file over a bytes-like object that, unlike ``io.BytesIO``, never copies a
    memoryview (an archive member can be hundreds of MB)."""

    def __init__(self, data: bytes) -> None:
        self.view = memoryview(data).cast("B")
        self.pos = 0

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: len(self.view)}[whence]
        self.pos = max(0, base + offset)
        return self.pos

    def tell(self) -> int:
        return self.pos

    def readinto(self, buffer) -> int:
        data = self.view[self.pos:self.pos + len(buffer)]
        buffer[:len(data)] = data
        self.pos += len(data)
        return len(data)


def _block_frames(channels: int) -> int:
    """Frames per decoded block: a block stays ``_BLOCK_SAMPLES`` whatever the channel count."""
    return max(1, _BLOCK_SAMPLES // channels)


def _check_rate(rate: int, source: str) -> None:
    if not MIN_RATE <= rate <= MAX_RATE:
        raise InputError(source, f"sample rate {rate} Hz, outside the {MIN_RATE}–{MAX_RATE} Hz accepted",
                         "unreadable")


def open_audio(data: bytes, source: str) -> tuple[AudioInfo, Iterator[np.ndarray]]:
    """Open wav / flac ``data``: its AudioInfo (``samples`` filled in once the chunks are all read)
    and its 16 kHz mono float32 chunks (see ``_to_16k_mono``). InputError when unreadable."""
    return _open(_ViewFile(data), source)


def open_audio_file(path: str) -> tuple[AudioInfo, Iterator[np.ndarray]]:
    """``open_audio`` for a file on disk, read a block at a time: memory stays one block, whatever
    the recording's length (``decode_audio`` of its bytes holds them all)."""
    return _open(path, path)


def _open(file, source: str) -> tuple[AudioInfo, Iterator[np.ndarray]]:
    import soundfile as sf

    try:
        f = sf.SoundFile(file)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as exc:
        raise _unreadable(source, exc) from None
    info = AudioInfo(int(f.samplerate), int(f.channels), 0, str(f.subtype))
    try:
        _check_rate(info.sample_rate, source)
    except InputError:
        f.close()
        raise
    return info, _to_16k_mono(_file_blocks(f, info, source), info.sample_rate, source)


def _file_blocks(f, info: AudioInfo, source: str) -> Iterator[np.ndarray]:
    """(n, C) float64 blocks of an open SoundFile, counting them into ``info.samples``; closes it."""
    import soundfile as sf

    frames = _block_frames(info.channels)
    with f:
        while True:
            try:
                block = f.read(frames, dtype="float64", always_2d=True)
            except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as exc:
                raise _unreadable(source, exc) from None
            if not len(block):
                return
            info.samples += len(block)
            yield block


def _unreadable(source: str, exc: Exception) -> InputError:
    # no object address (messages stay deterministic), no second copy of a path already in source
    detail = re.sub(r"^Error opening <[^>]*>: ", "", str(exc).strip()).removeprefix(f"Error opening {source!r}: ")
    return InputError(source, f"not readable audio: {detail}", "unreadable")


def open_array(x: np.ndarray, rate: int, source: str) -> tuple[AudioInfo, Iterator[np.ndarray]]:
    """(N,) or (N, C) integer PCM or float samples in memory at ``rate`` Hz: their AudioInfo and
    their 16 kHz mono float32 chunks (see ``_to_16k_mono``)."""
    if x.ndim not in (1, 2) or x.ndim == 2 and x.shape[1] == 0:
        raise InputError(source, f"audio {x.dtype} {x.shape}: expected (N,) or (N, C) samples", "unreadable")
    _check_rate(rate, source)
    channels = 1 if x.ndim == 1 else x.shape[1]
    frames = _block_frames(channels)
    blocks = (pcm_to_float(x[i:i + frames], source) for i in range(0, len(x), frames))
    return AudioInfo(rate, channels, len(x), f"array {x.dtype}"), _to_16k_mono(blocks, rate, source)


def decode_audio(data: bytes, source: str) -> tuple[np.ndarray, AudioInfo]:
    """Decode and resample: returns ((N,) float32 at 16 kHz, in [-1, 1] full scale, AudioInfo)."""
    info, chunks = open_audio(data, source)
    return np.concatenate(list(chunks)), info


def _to_16k_mono(blocks: Iterable[np.ndarray], rate: int, source: str) -> Iterator[np.ndarray]:
    """(n,) or (n, C) float64 blocks in [-1, 1] at ``rate`` Hz → (m,) float32 16 kHz mono chunks,
    with the checks every input gets: finite samples, then (after the last chunk: a caller
    writing the chunks out discards them on the InputError) not empty, long enough for HuBERT,
    not silent."""
    received = 0

    def mono_blocks() -> Iterator[np.ndarray]:
        nonlocal received
        for block in blocks:
            if not np.isfinite(block).all():
                raise InputError(source, "non-finite audio samples", "unreadable")
            received += len(block)
            yield block.mean(axis=1) if block.ndim == 2 else block

    produced, audible = 0, False
    for chunk in _resampled(mono_blocks(), rate):
        produced += len(chunk)
        audible = audible or bool(np.any(chunk))
        yield chunk.astype(np.float32)
    if received == 0:
        raise InputError(source, "audio has no samples", "unreadable")
    if produced < MIN_SAMPLES:
        raise InputError(source, f"{produced} samples at 16 kHz, fewer than the {MIN_SAMPLES} HuBERT needs",
                         "audio_too_short")
    if not audible:
        raise InputError(source, "audio is silent (all samples zero)", "silent_audio")


def _resampled(mono_blocks: Iterable[np.ndarray], rate: int) -> Iterator[np.ndarray]:
    """(n,) float64 blocks at ``rate`` Hz → float64 chunks at 16 kHz through one soxr VHQ stream,
    flushed at the end: the same samples as ``soxr.resample`` of the whole signal."""
    if rate == SAMPLE_RATE:
        yield from mono_blocks
        return
    import soxr

    stream = soxr.ResampleStream(rate, SAMPLE_RATE, 1, dtype="float64", quality="VHQ")
    for mono in mono_blocks:
        yield stream.resample_chunk(mono)
    yield stream.resample_chunk(np.zeros(0), last=True)


def pcm_to_float(x: np.ndarray, source: str) -> np.ndarray:
    """Integer PCM (full scale of its width) or float samples → float64 in [-1, 1]."""
    if x.dtype.kind in "iu" and x.dtype.itemsize in (1, 2, 4):
        if x.dtype.kind == "u":  # unsigned PCM is offset binary (8-bit WAV)
            return (x.astype(np.float64) - 2 ** (8 * x.dtype.itemsize - 1)) / 2 ** (8 * x.dtype.itemsize - 1)
        return x.astype(np.float64) / 2 ** (8 * x.dtype.itemsize - 1)
    if x.dtype.kind == "f":
        return x.astype(np.float64)
    raise InputError(source, f"audio samples of type {x.dtype}, expected integer PCM or floats", "unreadable")
