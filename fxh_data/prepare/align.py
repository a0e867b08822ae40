"""Audio ↔ scan alignment: 16 kHz audio against scans at an integer frame rate (docs/facts.md §4).

At BIWI's 25 fps a frame is exactly 640 samples; at VOCASET's 30 fps it is 533⅓, so sample
counts are always computed with integer arithmetic from the frame count: T frames own
``floor(T · 16000 / fps)`` samples, and N samples hold ``floor(N · fps / 16000)`` whole frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

SAMPLE_RATE = 16_000  # Hz: every recording is decoded to it (io.audio), the encoder hears it (docs/facts.md §4)
# Frame rates scans are commonly captured or exported at (film, PAL, NTSC, 4D scanners), fps:
# the rates a misalignment hint tries besides the corpora's own.
CAPTURE_RATES = (24, 25, 30, 50, 60, 100, 120)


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
    def cropped_samples(self) -> int:
        return samples_for(self.frames, self.fps)

    def within(self, tolerance_s: float) -> bool:
        return abs(self.mismatch_s) <= tolerance_s


def align(scan_frames: int, audio_samples: int, fps: int) -> Alignment:
    t = min(scan_frames, frames_in(audio_samples, fps))
    mismatch = round(audio_samples / SAMPLE_RATE - scan_frames / fps, 6)
    return Alignment(t, scan_frames, audio_samples, mismatch, fps)


def rate_hint(scan_frames: int, audio_samples: int, assumed_fps: int, tolerance_s: float, rates: Iterable[int]) -> str:
    """For a scan of ``scan_frames`` frames taken at ``assumed_fps`` whose duration disagrees with
    its audio's (``audio_samples`` at 16 kHz): ' (the ratio 2.40 is 60 fps read as 25: --source-fps
    60?)', where at one of ``rates`` the scan would last as long as the audio within
    ``tolerance_s`` seconds (the closest such rate; the ratio is scan over audio duration as
    measured); '' where none does."""
    audio_s = audio_samples / SAMPLE_RATE
    if audio_s <= 0 or scan_frames <= 0:
        return ""
    fits = sorted((abs(scan_frames / r - audio_s), r) for r in set(rates)
                  if r != assumed_fps and abs(scan_frames / r - audio_s) <= tolerance_s)
    if not fits:
        return ""
    rate = fits[0][1]
    ratio = scan_frames / assumed_fps / audio_s
    return f" (the ratio {ratio:.2f} is {rate} fps read as {assumed_fps}: --source-fps {rate}?)"
