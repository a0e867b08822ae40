"""Audio ↔ scan alignment: 16 kHz audio against scans at an integer frame rate (docs/facts.md §4).

At BIWI's 25 fps a frame is exactly 640 samples; at VOCASET's 30 fps it is 533⅓, so sample
counts are always computed with integer arithmetic from the frame count: T frames own
``floor(T · 16000 / fps)`` samples, and N samples hold ``floor(N · fps / 16000)`` whole frames.
"""

from __future__ import annotations

from dataclasses import dataclass

SAMPLE_RATE = 16_000  # Hz: every recording is decoded to it (io.audio), the encoder hears it (docs/facts.md §4)


def samples_for(frames: int, fps: int) -> int:
    """Audio samples (16 kHz) that T frames at ``fps`` cover: floor(T · 16000 / fps)."""
    return frames * SAMPLE_RATE // fps


def frames_in(samples: int, fps: int) -> int:
    """Whole frames at ``fps`` in N samples of 16 kHz audio: floor(N · fps / 16000)."""
    return samples * fps // SAMPLE_RATE


@dataclass(frozen=True)
class Alignment:
    """T = min(scan frames, whole audio frames); scans are cropped to T frames and the audio to
    ``samples_for(T, fps)`` samples."""

    frames: int  # T
    scan_frames: int  # at the output rate, after any frame-rate reduction
    audio_samples: int  # 16 kHz samples before cropping
    mismatch_s: float  # audio duration − scan duration, seconds (positive: audio longer)
    fps: int

    @property
    def audio_frames(self) -> int:
        return frames_in(self.audio_samples, self.fps)

    @property
    def cropped_samples(self) -> int:
        return samples_for(self.frames, self.fps)

    def within(self, tolerance_s: float) -> bool:
        return abs(self.mismatch_s) <= tolerance_s


def align(scan_frames: int, audio_samples: int, fps: int) -> Alignment:
    t = min(scan_frames, frames_in(audio_samples, fps))
    mismatch = round(audio_samples / SAMPLE_RATE - scan_frames / fps, 6)
    return Alignment(t, scan_frames, audio_samples, mismatch, fps)
