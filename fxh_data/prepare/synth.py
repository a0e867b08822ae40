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

from fxh_data.assets import SPEECH_WAV, biwi_region, biwi_topology
from fxh_data.corpora import BIWI_EMOTIONS, SequenceId
from fxh_data.corpora.biwi import KNOWN_GAPS, SUBJECTS
from fxh_data.errors import UsageError
from fxh_data.io.atomic import temporary_name, write_bytes
from fxh_data.io.mesh import write_obj
from fxh_data.io.outdir import OutputFolder
from fxh_data.io.vl import encode_vl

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
        raise UsageError(f"sentence ids run 1–80, got {bad}")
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
        request = (folder.previous or {}).get("request") or {}
        before = request.get("archives", []) + request.get("files", [])  # another layout's files too
        # an earlier corpus' archive or file, not rewritten
        for name in sorted(set(before) - set(summary["archives"]) - {"README-SYNTHETIC.txt"}):
            path = os.path.join(out, name)
            if os.path.isfile(path):
                os.remove(path)
        folder.write_marker({"synthetic": True, "archives": summary["archives"]})
    return summary


def _synth(out: str, opts: SynthOptions, progress: bool) -> dict:
    from isal import igzip

    from fxh_data import __version__
    from fxh_data.progress import bar as progress_bar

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


# --- the other layouts the README shows: VOCASET as distributed, the trainers' layout, a table ------
BIWI, VOCASET, TRAINERS, TABLE, SPEECH = "biwi", "vocaset", "faceformer", "table", "speech"
# motion that is no vertices (fxh_data.prepare.synth_motion): ARKit-52 weights, FLAME parameters, a rig, a model
LIVELINK, ARKIT_TABLE, ARTALK, ARKIT_RIG, FLAME_MODEL = "livelink", "arkit-table", "artalk", "arkit-rig", "flame-model"
LAYOUTS = (BIWI, VOCASET, TRAINERS, TABLE, SPEECH, LIVELINK, ARKIT_TABLE, ARTALK, ARKIT_RIG, FLAME_MODEL)
# The first frame number of the table layout's mesh folders: name_000000.obj … as Blender's OBJ
# export (from the scene's first frame, set to 0), Maya's and most Python exports write them.
TABLE_FIRST_FRAME = 0
VOCASET_SUBJECTS = ("FaceTalk_170728_03272_TA", "FaceTalk_170904_00128_TA", "FaceTalk_170725_00137_TA",
                    "FaceTalk_170915_00223_TA", "FaceTalk_170811_03274_TA", "FaceTalk_170913_03279_TA",
                    "FaceTalk_170904_03276_TA", "FaceTalk_170912_03278_TA", "FaceTalk_170811_03275_TA",
                    "FaceTalk_170908_03277_TA", "FaceTalk_170809_00138_TA", "FaceTalk_170731_00024_TA")  # VOCA's order
VOCASET_FPS, VOCASET_RATE = 60, 22_000
TABLE_SUBJECTS = ("M003", "W009", "M005", "W011", "M007", "W014")
# MEAD-style sequences per subject: (emotion, intensity, sentence, split)
TABLE_SEQUENCES = (("neutral", 1, 1, "train"), ("angry", 1, 1, "train"), ("angry", 2, 1, "train"),
                   ("happy", 1, 1, "train"), ("happy", 2, 1, "train"), ("neutral", 1, 2, "val"),
                   ("happy", 2, 2, "test"))
TABLE_FPS = 25
TABLE_GRID = (12, 10)  # rows × columns of the table layout's small face mesh
TABLE_HEADER = "subject,sequence,frames,audio,template,fps,emotion,intensity,sentence,split"
TOPOLOGY_PLY = "templates/FLAME_stand-in.ply"  # not FLAME (not redistributable): a surface of FLAME's vertex count
SPEECH_NAME = "speech.wav"
_LAYOUT_README = ("SYNTHETIC DATA made by `fxh-data synth --layout {layout}` (fxh {version}). Not {what}: "
                  "{made}. For tests, demos and benchmarks only.\n")
_MADE = "the same file layout, generated meshes and motion, cuts of one real speech recording"


@dataclass
class LayoutOptions:
    """``subjects``: how many (VOCASET's first N of ``VOCASET_SUBJECTS``, the table's of
    ``TABLE_SUBJECTS``); ``sentences``: VOCASET's ids 1–40; ``seconds``: mean sequence length."""

    subjects: int = 2
    sentences: tuple[int, ...] = (1, 2)
    seconds: float = 4.0
    seed: int = 0


def _grid_face(rows: int, cols: int, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A face-sized patch of an ellipsoid, ``width`` across (y up, the face looking along +z):
    vertices (rows·cols, 3) float64, triangles (2·(rows−1)·(cols−1), 3)."""
    u, v = np.meshgrid(np.linspace(-1.1, 1.1, cols), np.linspace(-1.0, 1.0, rows))
    x, y = np.sin(u) * width / 2, v * width * 0.65
    z = np.cos(u) * np.sqrt(np.clip(1 - 0.5 * v ** 2, 0, None)) * width / 3
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    i = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return verts, faces


def _vocaset_face() -> tuple[np.ndarray, np.ndarray]:
    """VOCASET's vertex count (5023 = 81·62 grid + 1) on a face-sized surface in metres, the last
    vertex the tip of a nose joined to its neighbours."""
    verts, faces = _grid_face(81, 62, 0.16)
    centre = int(np.argmin(np.abs(verts[:, 0]) + np.abs(verts[:, 1] - 0.005)))
    nose = verts[centre] + [0.0, 0.0, 0.025]
    around = [centre - 1, centre + 62, centre + 1, centre - 62]  # a ring around it: left, up, right, down
    fan = [[len(verts), around[k], around[(k + 1) % 4]] for k in range(4)]
    return np.vstack([verts, nose]), np.vstack([faces, fan])


def _openness(audio: np.ndarray, rate: int, frames: int, fps: int) -> np.ndarray:
    """(frames,) in [0, 1]: loudness of each frame of ``audio``, relative to its loud frames."""
    per = rate // fps
    seg = np.resize(audio, frames * per).reshape(frames, per)
    rms = np.sqrt((seg ** 2).mean(1))
    return np.clip(rms / max(float(np.percentile(rms, 95)), 1e-6), 0.0, 1.0)


def _animate(template: np.ndarray, openness: np.ndarray, height: float, rng: np.random.Generator) -> np.ndarray:
    """(T, V, 3) float32: the vertices below the mouth line (the lower third) open with ``openness``."""
    y = template[:, 1]
    lower = np.clip((y.max() - y) / np.ptp(y) - 0.55, 0, None) / 0.45  # 0 above the mouth, 1 at the chin
    frames = np.repeat(template[None], len(openness), 0)
    frames[:, :, 1] -= 0.08 * height * openness[:, None] * lower[None]
    frames += rng.normal(0.0, 1e-4 * height, frames.shape)
    return frames.astype(np.float32)


def _wav_at(audio: np.ndarray, rate: int) -> bytes:
    import soundfile as sf

    buf = io.BytesIO()
    sf.write(buf, audio, rate, subtype="PCM_16", format="WAV")
    return buf.getvalue()


def _vocaset_sequences(opts: LayoutOptions) -> dict:
    """The sequences both VOCASET layouts hold: {(subject, 'sentenceNN'): (frames (T, 5023, 3)
    float32 at 60 fps, audio (N,) float64 at 22 kHz)}, the templates and the faces."""
    import soxr

    if not 1 <= opts.subjects <= len(VOCASET_SUBJECTS):
        raise UsageError(f"VOCASET has {len(VOCASET_SUBJECTS)} subjects; asked for {opts.subjects}")
    bad = [i for i in opts.sentences if not 1 <= i <= 40]
    if bad:
        raise UsageError(f"VOCASET's sentence ids run 1–40, got {bad}")
    speech = soxr.resample(_Speech().x, RATE, VOCASET_RATE, quality="VHQ")
    base, faces = _vocaset_face()
    seqs, templates = {}, {}
    for s_index, subject in enumerate(VOCASET_SUBJECTS[:opts.subjects]):
        rng = np.random.default_rng([opts.seed, s_index, 1000])
        templates[subject] = base * (1.0 + 0.04 * rng.standard_normal(3)) + rng.normal(0, 0.002, 3)
        for sentence in sorted(set(opts.sentences)):
            rng = np.random.default_rng([opts.seed, s_index, sentence])
            t = max(2, int(round(opts.seconds * VOCASET_FPS * rng.uniform(0.85, 1.15))))
            n = t * VOCASET_RATE // VOCASET_FPS + int(rng.integers(0, VOCASET_RATE // VOCASET_FPS))
            audio = np.resize(np.roll(speech, -int(rng.integers(0, len(speech)))), n)
            frames = _animate(templates[subject], _openness(audio, VOCASET_RATE, t, VOCASET_FPS), 0.16, rng)
            seqs[(subject, f"sentence{sentence:02d}")] = (frames, audio)
    return {"sequences": seqs, "templates": templates, "faces": faces}


def _ply(verts: np.ndarray, faces: np.ndarray) -> bytes:
    import trimesh

    return trimesh.Trimesh(verts, faces, process=False).export(file_type="ply")


def _vocaset_files(opts: LayoutOptions) -> dict[str, bytes]:
    """VOCASET as distributed (docs/facts.md §7): every frame in one array, the pickles indexing it."""
    import pickle

    made = _vocaset_sequences(opts)
    rows, index, audio = [], {}, {}
    for (subject, seq), (frames, samples) in made["sequences"].items():
        index.setdefault(subject, {})[seq] = {f + 1: len(rows) + f for f in range(len(frames))}  # frames from 1
        rows.extend(frames)
        pcm = np.clip(np.rint(samples * 32767), -32768, 32767).astype(np.int16)
        audio.setdefault(subject, {})[seq] = {"audio": pcm, "sample_rate": VOCASET_RATE}
    buf = io.BytesIO()
    np.save(buf, np.stack(rows), allow_pickle=False)
    # written as VOCASET's own files are (pickles: what its users hold); fxh reads them back restricted
    return {"data_verts.npy": buf.getvalue(), "subj_seq_to_idx.pkl": pickle.dumps(index, protocol=2),
            "raw_audio_fixed.pkl": pickle.dumps(audio, protocol=2),
            "templates.pkl": pickle.dumps(made["templates"], protocol=2),
            TOPOLOGY_PLY: _ply(next(iter(made["templates"].values())), made["faces"])}


def _trainers_files(opts: LayoutOptions) -> dict[str, bytes]:
    """The trainers' layout of VOCASET as FaceFormer's ``process_voca_data.py`` writes it: 60 fps
    (T, 3V) arrays, the recordings as wavs, ``templates.pkl``, the topology under ``templates/``."""
    import pickle

    made = _vocaset_sequences(opts)
    files = {}
    for (subject, seq), (frames, samples) in made["sequences"].items():
        buf = io.BytesIO()
        np.save(buf, frames.reshape(len(frames), -1), allow_pickle=False)
        files[f"vertices_npy/{subject}_{seq}.npy"] = buf.getvalue()
        files[f"wav/{subject}_{seq}.wav"] = _wav_at(samples, VOCASET_RATE)
    files["templates.pkl"] = pickle.dumps(made["templates"], protocol=2)
    files[TOPOLOGY_PLY] = _ply(next(iter(made["templates"].values())), made["faces"])
    return files


def _table_files(opts: LayoutOptions) -> dict[str, bytes]:
    """A MEAD-style table corpus: ``LIST.csv``, per sequence a folder of OBJ frames numbered as
    Blender writes them (``<sequence>_000000.obj`` …, from ``TABLE_FIRST_FRAME``), its recording
    under ``audio/``, each subject's ``template.obj``."""
    if not 1 <= opts.subjects <= len(TABLE_SUBJECTS):
        raise UsageError(f"the table layout has up to {len(TABLE_SUBJECTS)} subjects; asked for {opts.subjects}")
    speech = _Speech()
    base, faces = _grid_face(*TABLE_GRID, 160.0)  # millimetre-like units
    files, lines = {}, [TABLE_HEADER]
    for s_index, subject in enumerate(TABLE_SUBJECTS[:opts.subjects]):
        rng = np.random.default_rng([opts.seed, s_index, 2000])
        template = base * (1.0 + 0.04 * rng.standard_normal(3))
        obj = io.BytesIO()
        write_obj(obj, template, faces)
        files[f"{subject}/template.obj"] = obj.getvalue()
        for q, (emotion, intensity, sentence, split) in enumerate(TABLE_SEQUENCES):
            rng = np.random.default_rng([opts.seed, s_index, q])
            seq = f"{emotion}_{intensity}_{sentence:03d}"
            t = max(2, int(round(opts.seconds * TABLE_FPS * rng.uniform(0.85, 1.15))))
            audio = speech.cut(rng, t * RATE // TABLE_FPS + int(rng.integers(0, RATE // TABLE_FPS)))
            frames = _animate(template, _openness(audio, RATE, t, TABLE_FPS) * (0.6 + 0.2 * intensity), 160.0, rng)
            for i, frame in enumerate(frames):
                obj = io.BytesIO()
                write_obj(obj, frame.astype(np.float64), faces)
                files[f"{subject}/{seq}/{seq}_{i + TABLE_FIRST_FRAME:06d}.obj"] = obj.getvalue()
            files[f"audio/{subject}_{seq}.wav"] = _wav_at(audio, RATE)
            lines.append(f"{subject},{seq},{subject}/{seq},audio/{subject}_{seq}.wav,{subject}/template.obj,"
                         f"{TABLE_FPS},{emotion},{intensity},{sentence},{split}")
    files["LIST.csv"] = ("\n".join(lines) + "\n").encode()
    return files


_WHAT = {VOCASET: "VOCASET", TRAINERS: "FaceFormer's processed VOCASET", TABLE: "the MEAD corpus",
         LIVELINK: "anyone's Live Link Face recordings", ARKIT_TABLE: "a recorded ARKit-52 corpus",
         ARTALK: "ARTalk's training data", ARKIT_RIG: "ICT-FaceKit's or any real face rig",
         FLAME_MODEL: "the FLAME model (licence-gated, never shipped by fxh)"}
_MOTION_MADE = "the same file layout, generated motion following cuts of one real speech recording"
_MADE_OF = {LIVELINK: _MOTION_MADE, ARKIT_TABLE: _MOTION_MADE, ARTALK: _MOTION_MADE,
            ARKIT_RIG: "the same folder of OBJs, a generated grid face and one generated local deformation per "
                       "ARKit-52 channel",
            FLAME_MODEL: "the same pickle of FLAME's array names and shapes, filled with random bases (its heads are "
                         "no faces)"}


def _layout_files(layout: str, opts: LayoutOptions) -> dict[str, bytes]:
    from fxh_data.prepare import synth_motion as m

    return {VOCASET: _vocaset_files, TRAINERS: _trainers_files, TABLE: _table_files, LIVELINK: m.livelink_files,
            ARKIT_TABLE: m.arkit_table_files, ARTALK: m.artalk_files, ARKIT_RIG: m.arkit_rig_files,
            FLAME_MODEL: m.flame_model_files}[layout](opts)


def synth_layout(out: str, layout: str, opts: LayoutOptions) -> dict:
    """Write ``layout`` (``LAYOUTS`` but BIWI: ``synth`` writes that) into ``out``, new, empty or
    an earlier corpus of fxh's (its files not rewritten now are removed). SPEECH is the bundled
    real recording (docs/facts.md §8) as ``speech.wav``, unlabelled; the others are synthetic and
    carry ``fxh-synthetic.json`` and a README saying so. Returns a summary."""
    from fxh_data import __version__

    if layout == SPEECH:
        with open(SPEECH_WAV, "rb") as f:
            files = {SPEECH_NAME: f.read()}
    elif layout in _WHAT:
        files = _layout_files(layout, opts)
        files["README-SYNTHETIC.txt"] = _LAYOUT_README.format(layout=layout, version=__version__,
                                                              what=_WHAT[layout],
                                                              made=_MADE_OF.get(layout, _MADE)).encode()
        files["fxh-synthetic.json"] = json.dumps({"synthetic": True, "tool": "fxh", "version": __version__,
                                                  "layout": layout, "options": opts.__dict__}, sort_keys=True,
                                                 default=list).encode()
    else:
        raise UsageError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    with OutputFolder(out, "corpus") as folder:
        request = (folder.previous or {}).get("request") or {}
        before = request.get("files", []) + request.get("archives", [])  # a BIWI-layout corpus' archives too
        folder.write_marker({"synthetic": layout != SPEECH, "files": sorted(set(before) | set(files))})
        for rel, data in files.items():
            os.makedirs(os.path.dirname(os.path.join(out, rel)), exist_ok=True)
            write_bytes(os.path.join(out, rel), data)
        for rel in sorted(set(before) - set(files)):  # an earlier corpus' file, not rewritten
            if os.path.isfile(os.path.join(out, rel)):
                os.remove(os.path.join(out, rel))
        folder.write_marker({"synthetic": layout != SPEECH, "files": sorted(files)})
    per_sentence = opts.subjects * len(set(opts.sentences))
    sequences = {TABLE: opts.subjects * len(TABLE_SEQUENCES), SPEECH: 0, ARKIT_RIG: 0,
                 FLAME_MODEL: 0}.get(layout, per_sentence)
    return {"out": out, "layout": layout, "synthetic": layout != SPEECH, "files": len(files), "sequences": sequences,
            "bytes": sum(len(d) for d in files.values())}
