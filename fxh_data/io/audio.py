"""Audio decoding: wav / flac of any rate, sample width and channel count → 16 kHz mono float32.

libsndfile (soundfile) decodes; soxr resamples (its 'VHQ' setting). The channels are averaged.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

TARGET_RATE = 16_000
MIN_SAMPLES = 400  # HuBERT's conv front end needs at least one 400-sample window (FACTS.md §4)
AUDIO_SUFFIXES = (".wav", ".flac")


@dataclass
class AudioInfo:
    sample_rate: int  # Hz, as stored
    channels: int
    samples: int  # per channel, as stored
    subtype: str  # e.g. 'PCM_16', 'FLOAT'


def decode_audio(data: bytes, source: str) -> tuple[np.ndarray, AudioInfo]:
    """Decode and resample: returns ((N,) float32 at 16 kHz, in [-1, 1] full scale, AudioInfo)."""
    import soundfile as sf

    try:
        with sf.SoundFile(io.BytesIO(data)) as f:
            info = AudioInfo(int(f.samplerate), int(f.channels), 0, str(f.subtype))
            x = f.read(dtype="float64", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as exc:
        detail = re.sub(r"^Error opening <[^>]*>: ", "", str(exc).strip())  # no object address: messages stay deterministic
        raise InputError(source, f"not readable audio: {detail}", "unreadable") from None
    info.samples = int(x.shape[0])
    return to_16k_mono(x, info.sample_rate, source), info


def to_16k_mono(x: np.ndarray, rate: int, source: str) -> np.ndarray:
    """(N,) or (N, C) float samples in [-1, 1] at ``rate`` Hz → (M,) float32 16 kHz mono, with the
    checks every input gets (not empty, long enough for HuBERT, not silent)."""
    if x.shape[0] == 0:
        raise InputError(source, "audio has no samples", "unreadable")
    mono = x.mean(axis=1) if x.ndim == 2 else x
    if rate != TARGET_RATE:
        import soxr

        mono = soxr.resample(mono, rate, TARGET_RATE, quality="VHQ")
    if len(mono) < MIN_SAMPLES:
        raise InputError(source, f"{len(mono)} samples at 16 kHz, fewer than the {MIN_SAMPLES} HuBERT needs",
                         "audio_too_short")
    if not np.any(mono):
        raise InputError(source, "audio is silent (all samples zero)", "silent_audio")
    return mono.astype(np.float32)


def pcm_to_float(x: np.ndarray, source: str) -> np.ndarray:
    """Integer PCM (full scale of its width) or float samples → float64 in [-1, 1]."""
    if x.dtype.kind in "iu" and x.dtype.itemsize in (1, 2, 4):
        if x.dtype.kind == "u":  # unsigned PCM is offset binary (8-bit WAV)
            return (x.astype(np.float64) - 2 ** (8 * x.dtype.itemsize - 1)) / 2 ** (8 * x.dtype.itemsize - 1)
        return x.astype(np.float64) / 2 ** (8 * x.dtype.itemsize - 1)
    if x.dtype.kind == "f":
        if not np.isfinite(x).all():
            raise InputError(source, "non-finite audio samples", "unreadable")
        return x.astype(np.float64)
    raise InputError(source, f"audio samples of type {x.dtype}, expected integer PCM or floats", "unreadable")
