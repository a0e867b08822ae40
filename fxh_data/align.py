"""Audio ↔ scan alignment at 25 fps: 640 samples of 16 kHz audio a frame (FACTS.md §4)."""

from __future__ import annotations

from dataclasses import dataclass

FPS = 25
SAMPLE_RATE = 16_000
SAMPLES_PER_FRAME = SAMPLE_RATE // FPS  # 640
DEFAULT_TOLERANCE_S = 0.2


@dataclass(frozen=True)
class Alignment:
    """T = min(scan frames, whole audio frames); both are cropped to T frames / T·640 samples."""

    frames: int  # T
    scan_frames: int
    audio_samples: int  # 16 kHz samples before cropping
    mismatch_s: float  # audio duration − scan duration, seconds (positive: audio longer)

    @property
    def audio_frames(self) -> int:
        return self.audio_samples // SAMPLES_PER_FRAME

    def within(self, tolerance_s: float) -> bool:
        return abs(self.mismatch_s) <= tolerance_s


def align(scan_frames: int, audio_samples: int) -> Alignment:
    t = min(scan_frames, audio_samples // SAMPLES_PER_FRAME)
    mismatch = round(audio_samples / SAMPLE_RATE - scan_frames / FPS, 6)
    return Alignment(t, scan_frames, audio_samples, mismatch)
