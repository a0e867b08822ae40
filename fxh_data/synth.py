"""A synthetic corpus in BIWI's distributed format, built on the real BIWI topology.

It is what the README's main job and the tests run on, and what the benchmarks scale up. Every
archive carries ``fxh-synthetic.json`` and a README saying it is synthetic; a dataset prepared
from it says ``"synthetic": true`` in its manifest.

Per subject: the real BIWI face, rotated into BIWI's raw orientation (π about x) and scaled by
about 190 per axis with a per-subject variation, so values look like millimetres. Per sequence:
a cut of a real speech recording at 44.1 kHz; the lower lip (``lve`` region below the mouth
line) opens with the audio's loudness in each 40 ms frame; emotional sequences add a slow
upper-face (``fdd``) motion. BIWI's known gaps (docs/facts.md §1) are reproduced as missing scans
with their audio present, and some audio runs a few frames longer than its scan.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from dataclasses import dataclass

import numpy as np

from .assets import SPEECH_WAV, biwi_region, biwi_topology
from .corpora import BIWI_EMOTIONS, SequenceId
from .corpora.biwi import KNOWN_GAPS, SUBJECTS
from .io.atomic import temporary_name, write_bytes
from .io.mesh import write_obj
from .io.outdir import OutputFolder
from .io.vl import encode_vl

RATE = 44_100
SAMPLES_PER_FRAME_44K = RATE // 25  # 1764
_README = ("SYNTHETIC DATA made by `fxh-data synth` (fxh {version}). Not the BIWI corpus: same layout "
           "and byte format, the real BIWI mesh topology, generated motion and cuts of one real speech "
           "recording. For tests, demos and benchmarks only.\n")


@dataclass
class SynthOptions:
    subjects: tuple[str, ...] = SUBJECTS
    sentences: tuple[int, ...] = tuple(range(1, 81))  # FaceXHuBERT ids: 1–40 → '01'…'40', 41–80 → 'e01'…'e40'
    seconds: float = 4.0  # mean scan duration
    seed: int = 0
    gaps: bool = True
    compresslevel: int = 1


def _tarinfo(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = size, 1262304000, 0o644  # BIWI-era timestamp, fixed for determinism
    return info


def _add(tf: tarfile.TarFile, name: str, data: bytes) -> None:
    tf.addfile(_tarinfo(name, len(data)), io.BytesIO(data))


class _Speech:
    def __init__(self) -> None:
        import soundfile as sf

        x, rate = sf.read(SPEECH_WAV, dtype="float64", always_2d=True)
        if rate != RATE:
            raise RuntimeError(f"{SPEECH_WAV}: expected {RATE} Hz, got {rate}")
        self.x = x.mean(1)
        frames = len(self.x) // SAMPLES_PER_FRAME_44K
        rms = np.sqrt((self.x[: frames * SAMPLES_PER_FRAME_44K].reshape(frames, -1) ** 2).mean(1))
        self.loud = np.percentile(rms, 95)

    def cut(self, rng: np.random.Generator, n: int) -> np.ndarray:
        start = int(rng.integers(0, len(self.x)))
        return np.resize(np.roll(self.x, -start), n)

    def openness(self, audio: np.ndarray, frames: int) -> np.ndarray:
        """(frames,) in [0, 1]: loudness of each 40 ms frame of ``audio``, relative to the loud
        frames of the same cut (as a speaker's mouth follows their own level, and as the model
        sees it after per-utterance standardisation)."""
        seg = np.resize(audio, frames * SAMPLES_PER_FRAME_44K).reshape(frames, -1)
        rms = np.sqrt((seg ** 2).mean(1))
        return np.clip(rms / max(np.percentile(rms, 95), 1e-3 * self.loud), 0.0, 1.0)


class _Face:
    def __init__(self) -> None:
        self.topo, self.faces = biwi_topology()
        lips = biwi_region("lve")
        mouth_y = np.median(self.topo[lips, 1])
        self.lower = lips[self.topo[lips, 1] < mouth_y]
        self.upper = lips[self.topo[lips, 1] >= mouth_y]
        self.brow = biwi_region("fdd")

    def subject(self, index: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-subject raw-unit map: raw = (topo * flip) * scale + offset."""
        rng = np.random.default_rng([seed, index, 0])
        scale = 190.0 * (1.0 + 0.06 * rng.standard_normal(3))
        offset = np.array([0.0, 0.0, 0.0]) + rng.normal(0.0, 15.0, 3)
        return scale, offset

    def raw(self, topo_frames: np.ndarray, scale: np.ndarray, offset: np.ndarray) -> np.ndarray:
        return (topo_frames * np.array([1.0, -1.0, -1.0]) * scale + offset).astype(np.float32)

    def frames(self, rng: np.random.Generator, openness: np.ndarray, emotional: bool) -> np.ndarray:
        """(T, V, 3) float64 in topology units."""
        t = len(openness)
        shape_var = 1.0 + 0.1 * rng.standard_normal()
        v = np.repeat(self.topo[None], t, axis=0)
        v[:, self.lower, 1] -= 0.025 * shape_var * openness[:, None]
        v[:, self.upper, 1] += 0.008 * shape_var * openness[:, None]
        if emotional:
            phase = rng.uniform(0, 2 * np.pi)
            brow = 0.010 * np.sin(2 * np.pi * 0.8 * np.arange(t) / 25.0 + phase)
            v[:, self.brow, 1] += brow[:, None]
        v += rng.normal(0.0, 5e-4, v.shape)
        return v


def _sequences(opts: SynthOptions) -> list[str]:
    bad = [i for i in opts.sentences if not 1 <= i <= 80]
    if bad:
        raise ValueError(f"sentence ids run 1–80, got {bad}")
    return [f"{i:02d}" if i <= 40 else f"e{i - 40:02d}" for i in sorted(set(opts.sentences))]


def _wav(audio: np.ndarray) -> bytes:
    import soundfile as sf

    buf = io.BytesIO()
    sf.write(buf, audio, RATE, subtype="PCM_16", format="WAV")
    return buf.getvalue()


def _sequence_tar(seq: str, frames: np.ndarray, rng: np.random.Generator, folder: bool) -> bytes:
    buf = io.BytesIO()
    order = rng.permutation(len(frames))  # members in arbitrary order, as os.listdir gives them
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tf:
        for i in order:
            name = f"frame_{i + 1:03d}.vl"
            _add(tf, f"{seq}/{name}" if folder else name, encode_vl(frames[i]))
    return buf.getvalue()


def synth(out: str, opts: SynthOptions, progress: bool = True) -> dict:
    """Write ``faces0N.tgz`` and ``rest.tgz`` into ``out``; returns a summary. ``out`` must be
    new, empty or an earlier synthetic corpus of fxh's (``.fxh-corpus``)."""
    with OutputFolder(out, "corpus") as folder:
        folder.clear_partials(lambda name: name.endswith(".tgz") or name == "README-SYNTHETIC.txt")
        summary = _synth(out, opts, progress)
        before = ((folder.previous or {}).get("request") or {}).get("archives", [])
        for name in sorted(set(before) - set(summary["archives"])):  # an earlier corpus' archive, not rewritten
            path = os.path.join(out, name)
            if os.path.isfile(path):
                os.remove(path)
        folder.write_marker({"synthetic": True, "archives": summary["archives"]})
    return summary


def _synth(out: str, opts: SynthOptions, progress: bool) -> dict:
    from isal import igzip

    from . import __version__
    from .progress import bar as progress_bar

    face, speech = _Face(), _Speech()
    seqs = _sequences(opts)
    gaps = set(KNOWN_GAPS) if opts.gaps else set()
    groups = [g for g in np.array_split(np.array(opts.subjects, dtype=object), 5) if len(g)]
    readme = _README.format(version=__version__).encode()
    marker = json.dumps({"synthetic": True, "tool": "fxh", "version": __version__,
                         "options": {**opts.__dict__, "subjects": list(opts.subjects)}}, sort_keys=True).encode()
    summary = {"archives": [], "sequences": 0, "frames": 0, "missing_scans": [], "synthetic": True}
    audio_tar_items: list[tuple[str, bytes]] = []
    rigid: list[tuple[str, bytes]] = []
    bar = progress_bar(total=len(opts.subjects) * len(seqs), desc="synth", unit="seq", disable=not progress)
    for g, group in enumerate(groups, start=1):
        path = os.path.join(out, f"faces{g:02d}.tgz")
        with open(temporary_name(path), "wb") as raw, \
                igzip.IGzipFile(fileobj=raw, mode="wb", compresslevel=opts.compresslevel, mtime=0) as gz, \
                tarfile.open(fileobj=gz, mode="w|", format=tarfile.USTAR_FORMAT) as tf:
            _add(tf, "faces/README-SYNTHETIC.txt", readme)
            for subject in group:
                s_index = SUBJECTS.index(subject) if subject in SUBJECTS else len(SUBJECTS)
                scale, offset = face.subject(s_index, opts.seed)
                obj = io.BytesIO()
                write_obj(obj, face.raw(face.topo, scale, offset).astype(np.float64), face.faces, with_uv_normals=True)
                if s_index % 2 == 0:
                    _add(tf, f"faces/{subject}.obj", obj.getvalue())
                else:
                    rigid.append((f"rigid_scans/{subject}.obj", obj.getvalue()))
                for seq in seqs:
                    sid = SequenceId(subject, seq)
                    rng = np.random.default_rng([opts.seed, s_index, sid.sentence])
                    t = max(2, int(round(opts.seconds * 25 * rng.uniform(0.85, 1.15))))
                    extra = int(rng.choice([0, 0, 1, 2, 3]))
                    n_audio = (t + extra) * SAMPLES_PER_FRAME_44K + int(rng.integers(0, SAMPLES_PER_FRAME_44K))
                    audio = speech.cut(rng, n_audio)
                    audio_tar_items.append((f"audio/{subject}_{seq}_cut.wav", _wav(audio)))
                    if (subject, seq) in gaps:
                        summary["missing_scans"].append(sid.key)
                    else:
                        topo_frames = face.frames(rng, speech.openness(audio, t), sid.emotion == BIWI_EMOTIONS[1])
                        frames = face.raw(topo_frames, scale, offset)
                        _add(tf, f"faces/{subject}/{seq}.tar", _sequence_tar(seq, frames, rng, sid.sentence % 2 == 1))
                        summary["sequences"] += 1
                        summary["frames"] += t
                    bar.update()
        os.replace(temporary_name(path), path)
        summary["archives"].append(os.path.basename(path))
    bar.close()
    path = os.path.join(out, "rest.tgz")
    with open(temporary_name(path), "wb") as raw, \
            igzip.IGzipFile(fileobj=raw, mode="wb", compresslevel=opts.compresslevel, mtime=0) as gz, \
            tarfile.open(fileobj=gz, mode="w|", format=tarfile.USTAR_FORMAT) as tf:
        _add(tf, "README-SYNTHETIC.txt", readme)
        _add(tf, "fxh-synthetic.json", marker)
        for name, data in sorted(audio_tar_items):
            _add(tf, name, data)
        # An uncut recording beside the _cut one, as in BIWI: present, never used.
        if audio_tar_items:
            _add(tf, audio_tar_items[0][0].replace("_cut.wav", ".wav"), audio_tar_items[0][1])
        for name, data in rigid:
            _add(tf, name, data)
    os.replace(temporary_name(path), path)
    summary["archives"].append("rest.tgz")
    write_bytes(os.path.join(out, "README-SYNTHETIC.txt"), readme)
    summary["bytes"] = sum(os.path.getsize(os.path.join(out, a)) for a in summary["archives"])
    return summary
