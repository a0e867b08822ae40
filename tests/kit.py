"""Builds small corpora by hand for the tests, by routes independent of fxh's own writers."""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import struct
import subprocess
import sys
import tarfile
import time
import tracemalloc
from contextlib import contextmanager

import numpy as np
import soundfile as sf
import trimesh  # noqa: F401  (imported here, so that no example counts its import)
from hypothesis import HealthCheck, event, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from fxh_data.errors import InputError


def vl_bytes(frame: np.ndarray) -> bytes:
    """A .vl frame written with struct, not with fxh's codec."""
    flat = [float(x) for x in np.asarray(frame, np.float32).ravel()]
    return struct.pack("<I", len(flat) // 3) + struct.pack(f"<{len(flat)}f", *flat)


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, unreferenced_extra: int = 0) -> bytes:
    """OBJ with vt/vn lines and f v/vt/vn faces, like BIWI's templates."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    lines += ["vt 0.5 0.5", "vn 0 0 1"]
    lines += [f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1" for a, b, c in np.asarray(faces).tolist()]
    return ("\n".join(lines) + "\n").encode()


def wav_bytes(samples: np.ndarray, rate: int, subtype: str = "PCM_16") -> bytes:
    buf = io.BytesIO()
    sf.write(buf, samples, rate, subtype=subtype, format="WAV")
    return buf.getvalue()


def tar_bytes(members: dict[str, bytes], order: list[str] | None = None, gz: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        for name in order or list(members):
            info = tarfile.TarInfo(name)
            info.size = len(members[name])
            tf.addfile(info, io.BytesIO(members[name]))
    return buf.getvalue()


def write_tgz(path: str, members: dict[str, bytes]) -> None:
    with open(path, "wb") as f:
        f.write(tar_bytes(members, gz=True))


def small_face(seed: int = 0, n: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A small random mesh in mm-like units: vertices (n, 3) float64, triangles (n-2, 3)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 50, (n, 3)) + [10.0, -20.0, 700.0]
    faces = np.array([[0, i, i + 1] for i in range(1, n - 1)])
    return v, faces


def frames_around(template: np.ndarray, t: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (template[None] + rng.normal(0, 2, (t,) + template.shape)).astype(np.float32)


def noise_audio(seconds: float, rate: int, seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    return 0.3 * np.sin(np.linspace(0, 200 * seconds, n)) + 0.01 * rng.standard_normal(n)


def ply_ascii(vertices: np.ndarray, faces: np.ndarray, scalar: str = "float") -> bytes:
    """An ASCII PLY written by hand (not by trimesh or fxh), its coordinates declared ``scalar``
    (PLY's ``float`` or ``double``) and written as float64 reprs."""
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", *(f"property {scalar} {c}" for c in "xyz"),
            f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    body = [f"{x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    body += [f"3 {a} {b} {c}" for a, b, c in np.asarray(faces).tolist()]
    return ("\n".join(head + body) + "\n").encode()


FLAME_VERTICES = 5023


def flame_like(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 5023-vertex stand-in for the FLAME topology (which is not redistributable): vertices
    (5023, 3) float64 in metres around a head-sized blob, a triangle fan (5021, 3)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 0.05, (FLAME_VERTICES, 3)) + [0.0, -0.02, 0.1]
    faces = np.array([[0, i, i + 1] for i in range(1, FLAME_VERTICES - 1)])
    return v, faces


def write_vocaset(folder: str, sequences: dict[tuple[str, str], tuple[int, float]], seed: int = 0,
                  extra_index: dict | None = None, extra_audio: dict | None = None) -> dict:
    """A VOCASET-format corpus as distributed: ``sequences`` maps (subject, 'sentenceNN') to
    (frames at 60 fps, audio seconds at 22 kHz). Rows are interleaved across sequences so that a
    reader must follow the index; frames are numbered from 1. Returns the arrays written:
    {'verts': (N, 5023, 3) float32, 'index': ..., 'audio': ..., 'templates': ..., 'faces': ...}."""
    import os
    import pickle

    rng = np.random.default_rng(seed)
    base, faces = flame_like(seed)
    subjects = sorted({s for s, _ in sequences})
    templates = {s: base + rng.normal(0, 0.002, base.shape) for s in subjects}
    total = sum(n for n, _ in sequences.values())
    order = rng.permutation(total)  # row of the k-th frame overall
    verts = np.empty((total, FLAME_VERTICES, 3), np.float32)
    index: dict = {}
    audio: dict = {}
    k = 0
    for (subject, seq), (n, seconds) in sequences.items():
        index.setdefault(subject, {})[seq] = {}
        for frame in range(1, n + 1):
            row = int(order[k])
            verts[row] = templates[subject] + 0.003 * np.sin(frame / 7.0 + rng.normal(0, 0.1, base.shape))
            index[subject][seq][frame] = row
            k += 1
        pcm = (noise_audio(seconds, 22000, seed=k) * 20000).astype(np.int16)
        audio.setdefault(subject, {})[seq] = {"audio": pcm, "sample_rate": 22000}
    for subject, seqs in (extra_index or {}).items():  # may be malformed on purpose
        index[subject] = {**index.get(subject, {}), **seqs} if isinstance(seqs, dict) else seqs
    for subject, seqs in (extra_audio or {}).items():
        audio.setdefault(subject, {}).update(seqs)
    os.makedirs(os.path.join(folder, "templates"), exist_ok=True)
    np.save(os.path.join(folder, "data_verts.npy"), verts)
    for name, obj in (("subj_seq_to_idx.pkl", index), ("raw_audio_fixed.pkl", audio), ("templates.pkl", templates)):
        with open(os.path.join(folder, name), "wb") as f:
            pickle.dump(obj, f, protocol=2)  # the files date from Python 2
    with open(os.path.join(folder, "templates", "FLAME_sample.ply"), "wb") as f:
        f.write(ply_ascii(base, faces))
    return {"verts": verts, "index": index, "audio": audio, "templates": templates, "faces": faces}


def legacy_state(model) -> dict:
    """A FaceXHuBERT state dict as the authors saved it: transformers-4.7 names for the weight norm
    of the positional convolution (``weight_g``/``weight_v``)."""
    return {k.replace("parametrizations.weight.original0", "weight_g").replace("parametrizations.weight.original1",
                                                                                "weight_v"): v.clone()
            for k, v in model.state_dict().items()}


def pc2_by_hand(frames: np.ndarray) -> bytes:
    """A PC2 point cache written with struct, not with fxh's writer."""
    t, v, _ = frames.shape
    head = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, v, 0.0, 1.0, t)
    return head + struct.pack(f"<{t * v * 3}f", *np.asarray(frames, np.float32).ravel().tolist())


def mdd_by_hand(frames: np.ndarray, fps: float) -> bytes:
    """An MDD point cache (big-endian) written with struct, not with fxh's writer."""
    t, v, _ = frames.shape
    times = struct.pack(f">{t}f", *[i / fps for i in range(t)])
    points = struct.pack(f">{t * v * 3}f", *np.asarray(frames, np.float32).ravel().tolist())
    return struct.pack(">ii", t, v) + times + points


# Python lines that print the running process's peak memory in KiB: VmHWM, its high-water mark
# since exec (ru_maxrss would count the memory of the process that forked it, a busy test worker).
PRINT_PEAK_KIB = """
with open("/proc/self/status") as _f:
    print(next(int(line.split()[1]) for line in _f if line.startswith("VmHWM:")))
"""


@st.composite
def mutated(draw, base: bytes, max_ops: int = 4) -> bytes:
    """``base`` with a few byte flips, truncations and insertions."""
    data = bytearray(base)
    for _ in range(draw(st.integers(0, max_ops))):
        pos = draw(st.integers(0, len(data)))
        op = draw(st.sampled_from(["flip", "truncate", "insert"]))
        if op == "flip" and pos < len(data):
            data[pos] ^= draw(st.integers(1, 255))
        elif op == "truncate":
            del data[pos:]
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=32))
    return bytes(data)


def file_hashes(folder: str) -> dict[str, str]:
    """sha256 of the dataset's data files (the manifest and the folder's marker name the inputs
    and the command, so they differ between routes to the same data)."""
    out = {}
    for name in sorted(os.listdir(folder)):
        if name not in ("manifest.json", ".fxh-dataset"):
            with open(os.path.join(folder, name), "rb") as f:
                out[name] = hashlib.sha256(f.read()).hexdigest()
    return out


def tree(folder):
    """{relative path: (sha256, mtime_ns)} of every file below ``folder``."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            p = os.path.join(root, name)
            with open(p, "rb") as f:
                out[os.path.relpath(p, folder)] = (hashlib.sha256(f.read()).hexdigest(), os.stat(p).st_mtime_ns)
    return out


def one_line(stderr):
    """The one line of a user error on ``stderr``, asserting there is exactly one and no traceback."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


def wait_for(cond, timeout=60.0):
    """Poll ``cond()`` every 10 ms until it is true; fail after ``timeout`` seconds."""
    end = time.time() + timeout
    while not cond():
        assert time.time() < end, "the event never came"
        time.sleep(0.01)


# --- hostile archives and audio (tests/test_hostile_inputs.py, test_archive.py, test_audio.py) --------
TEMPLATE, FACES = small_face()
T = 10  # frames of a good sequence (0.4 s at 25 fps)


def frames_tar(t=T, seed=1, names=None):
    """A sequence tar of ``t`` good frames (member names ``frame_NNN.vl`` unless given)."""
    frames = frames_around(TEMPLATE, t, seed=seed)
    names = names or [f"frame_{i + 1:03d}.vl" for i in range(t)]
    return tar_bytes({n: vl_bytes(f) for n, f in zip(names, frames, strict=True)})


def audio_for(t=T, rate=44100):
    return wav_bytes(noise_audio(t / 25 + 0.02, rate), rate)


def pax_header(records: bytes) -> bytes:
    """A PAX extended header block carrying ``records`` as they are, malformed or not."""
    info = tarfile.TarInfo("././@PaxHeader")
    info.type = tarfile.XHDTYPE
    info.size = len(records)
    return info.tobuf(tarfile.USTAR_FORMAT) + records + bytes(-len(records) % 512)


def wav_claiming_rate(rate: int) -> bytes:
    """90 KB of 16 kHz 16-bit audio whose header says ``rate`` Hz."""
    w = bytearray(wav_bytes(noise_audio(45000 / 16000, 16000), 16000))
    w[24:32] = struct.pack("<II", rate, 2 * rate % 2**32)  # sample rate, byte rate
    return bytes(w)


MEMBER_03 = "case.tgz:faces/F1/03.tar"


# --- bounded reads: the readers' property tests (tests/test_vl.py, test_archive.py, test_mesh.py, test_audio.py) ---
# Each example runs under a time and memory guard; a reader gives its result or one InputError.
GUARD_S = 2.0  # seconds one example may run: a reader that loops is interrupted, and fails


MEMORY_BOUND = 32 << 20  # bytes one example may allocate at its peak (inputs are a few KB)


FUZZ = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class Hang(Exception):
    """A reader ran past GUARD_S."""


@contextmanager
def bounded():
    """Fail the body when it runs past GUARD_S (an alarm interrupts a Python loop) or allocates
    more than MEMORY_BOUND at its peak (tracemalloc sees Python's and numpy's allocations)."""
    def alarm(signum, frame):
        raise Hang(f"still running after {GUARD_S} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, GUARD_S)
    tracemalloc.start()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < MEMORY_BOUND, f"{peak} bytes allocated"


def outcome(read, *args):
    """``read(*args)``, or the InputError it raised; any other exception fails the test."""
    with bounded():
        try:
            got = read(*args)
        except InputError as exc:
            assert str(exc).startswith(f"{exc.source}: ") and exc.reason, exc
            tally(f"InputError {exc.reason}")
            return exc
    tally("read")
    return got


def tally(what: str) -> None:
    """Count an outcome under a property test (``--hypothesis-show-statistics`` shows their spread)."""
    if currently_in_test_context():
        event(what)


FRAME = np.random.default_rng(0).normal(0, 100, (7, 3)).astype(np.float32)


OPTS = dict(progress=False, shard_bytes=3_000_000)


def cli(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "fxh_cli.data", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, **kw)


BRUTE_FORCE_CHUNK = 50


def brute_force_distances(points: np.ndarray, face: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each point against every triangle, float64, by a method of its own: the distance to the
    plane where the point's projection is inside the triangle (barycentric weights from signed
    areas), else to the nearest of the three edges."""
    if len(points) > BRUTE_FORCE_CHUNK:  # (chunk, F, 3) temporaries: ~50 MB each on the BIWI face
        return np.concatenate([brute_force_distances(points[i:i + BRUTE_FORCE_CHUNK], face, faces)
                               for i in range(0, len(points), BRUTE_FORCE_CHUNK)])
    p = np.asarray(points, np.float64)[:, None]  # (N, 1, 3) against (F, 3) corners
    a, b, c = (face[faces[:, i]][None] for i in range(3))
    ab, ac, ap = b - a, c - a, p - a
    normal = np.cross(ab, ac)
    area2 = (normal * normal).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        w_b = (np.cross(ap, ac) * normal).sum(-1) / area2
        w_c = (np.cross(ab, ap) * normal).sum(-1) / area2
        inside = (w_b >= 0) & (w_c >= 0) & (w_b + w_c <= 1)
        plane = np.abs((ap * normal).sum(-1)) / np.sqrt(area2)

    def segment(s, e):
        d = e - s
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip(np.nan_to_num(((p - s) * d).sum(-1) / (d * d).sum(-1)), 0, 1)
        return np.linalg.norm(p - (s + t[..., None] * d), axis=-1)

    edges = np.minimum(np.minimum(segment(a, b), segment(b, c)), segment(c, a))
    return np.where(inside, plane, edges).min(1)


LIVE_LINK_HEADER = (  # Live Link Face's CSV columns, as the app writes them (written out here, not fxh's constants)
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,EyeSquintLeft,"
    "EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,EyeLookOutRight,EyeLookUpRight,EyeSquintRight,"
    "EyeWideRight,JawForward,JawRight,JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,"
    "MouthSmileLeft,MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,MouthStretchLeft,"
    "MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,MouthShrugUpper,MouthPressLeft,MouthPressRight,"
    "MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,MouthUpperUpRight,BrowDownLeft,BrowDownRight,BrowInnerUp,"
    "BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,CheekSquintLeft,CheekSquintRight,NoseSneerLeft,NoseSneerRight,"
    "TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll"
).split(",")


def live_link_csv(numbers: np.ndarray, columns: list[str] | None = None,
                  start: tuple[int, int, int, int] = (13, 13, 4, 31), rate: int = 60, step: int = 2) -> bytes:
    """A Live Link Face take's CSV (synthetic): ``numbers`` (T, 61), the 52 weights and 9
    rotations in ``LIVE_LINK_HEADER``'s order; ``columns``: the header's order to write them in
    (a permutation of its names after the first two; default the app's); timecodes from
    ``start`` (HH, MM, SS, FF) ``step`` frames apart at ``rate``, each with a sub-frame, as
    'HH:MM:SS:FF.fff'."""
    names = LIVE_LINK_HEADER[2:]
    columns = columns or names
    order = [names.index(c) for c in columns]
    h, m, s, f = start
    frame = ((h * 60 + m) * 60 + s) * rate + f
    lines = [",".join(["Timecode", "BlendShapeCount", *columns])]
    for t, row in enumerate(np.asarray(numbers, np.float64)):
        n = frame + t * step
        hms = f"{n // (rate * 3600):02d}:{n // (rate * 60) % 60:02d}:{n // rate % 60:02d}"
        tc = f"{hms}:{n % rate:02d}.{652 - t % 3:03d}"
        lines.append(",".join([tc, str(len(columns)), *(f"{row[i]:.10f}" for i in order)]))
    return ("\n".join(lines) + "\n").encode()


def write_artalk(root: str, clips: dict[str, tuple[np.ndarray, np.ndarray]], splits: dict[str, str] | None = None,
                 lengths: dict[str, int] | None = None) -> None:
    """An ARTalk training folder (synthetic): name → ((T, 106) motion, 16 kHz audio) as
    ``motions/<name>.npy`` and ``audios/<name>.wav``; ``metadata.json`` in the maintainer's form
    ({split: [[name, seq_length]]}, ``splits``: name → split; ``lengths`` overrides a seq_length)
    or, without ``splits``, pull request #23's list of {audio_path, motion_path, duration}."""
    for sub in ("audios", "motions"):
        os.makedirs(os.path.join(root, sub), exist_ok=True)
    for name, (motion, audio) in clips.items():
        np.save(os.path.join(root, "motions", f"{name}.npy"), motion)
        with open(os.path.join(root, "audios", f"{name}.wav"), "wb") as f:
            f.write(wav_bytes(audio, 16000))
    lengths = lengths or {}
    if splits is None:
        meta = [{"audio_path": f"audios/{n}.wav", "motion_path": f"motions/{n}.npy", "duration": len(m) / 25}
                for n, (m, _) in clips.items()]
    else:
        meta = {}
        for name, (motion, _) in clips.items():
            meta.setdefault(splits[name], []).append([name, lengths.get(name, len(motion))])
    with open(os.path.join(root, "metadata.json"), "w") as f:
        json.dump(meta, f)


def mov_bytes(samples: np.ndarray, rate: int) -> bytes:
    """A .mov holding one 16-bit PCM audio track (synthetic: no video), written with PyAV."""
    import av

    buf = io.BytesIO()
    pcm = np.clip(np.round(np.asarray(samples, np.float64) * 32767), -32768, 32767).astype(np.int16)[None]
    with av.open(buf, "w", format="mov") as container:
        stream = container.add_stream("pcm_s16le", rate=rate, layout="mono")
        frame = av.AudioFrame.from_ndarray(pcm, format="s16", layout="mono")
        frame.sample_rate = rate
        for packet in [*stream.encode(frame), *stream.encode(None)]:
            container.mux(packet)
    return buf.getvalue()


def weights_table(folder: str, sequences: dict[tuple[str, str], np.ndarray], names: tuple[str, ...],
                  fps: int = 25, splits: dict[tuple[str, str], str] | None = None) -> str:
    """A table corpus of weights of a custom channel set by hand: per (subject, sequence) its
    (T, C) weights as an .npy, a wav of T frames' length, the channel names in ``names.txt``, the
    split where ``splits`` names one; returns LIST.csv's path."""
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "names.txt"), "w") as f:
        f.write("\n".join(names) + "\n")
    rows = ["subject,sequence,motion,channels,channel_set,audio,fps,split"]
    for i, ((subject, seq), weights) in enumerate(sorted(sequences.items())):
        np.save(os.path.join(folder, f"{subject}_{seq}.npy"), weights)
        sf.write(os.path.join(folder, f"{subject}_{seq}.wav"), noise_audio(len(weights) / fps, 16000, seed=i), 16000)
        split = (splits or {}).get((subject, seq), "")
        rows.append(f"{subject},{seq},{subject}_{seq}.npy,names.txt,custom,{subject}_{seq}.wav,{fps},{split}")
    path = os.path.join(folder, "LIST.csv")
    with open(path, "w") as f:
        f.write("\n".join(rows) + "\n")
    return path
