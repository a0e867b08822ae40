"""The synthetic layouts of motion that is no vertices (``fxh-data synth --layout …``): ARKit-52
weights as Live Link Face takes and as a table of ``.npy``, FLAME parameters in ARTalk's layout, and
what decodes them, a blendshape rig as ICT-FaceKit ships one and a FLAME-format model pickle.

All SYNTHETIC (``synth_layout`` adds the README and ``fxh-synthetic.json``): the weights follow one
real speech recording (``JawOpen``, ``MouthLowerDown*``, ``MouthFunnel`` with the loudness of each
frame, ``MouthClose`` with its quiet), with blinks every few seconds, a slow brow and head motion,
the other channels near zero; every weight in [0, 1]. The rig is a small grid face (metres) whose
52 targets are local deformations named by channel; the FLAME-format model has FLAME's array names
and shapes with random bases (never the licence-gated FLAME model). The same options give the same
bytes.
"""

from __future__ import annotations

import io
import json
import pickle
import re

import numpy as np

from fxh_data.corpora.artalk import FPS as ARTALK_FPS
from fxh_data.corpora.artalk import SPLITS as ARTALK_SPLITS
from fxh_data.errors import UsageError
from fxh_data.io.mesh import write_obj
from fxh_data.motion.channels import ARKIT52, LIVE_LINK_ROTATIONS
from fxh_data.motion.flame import FLAME_VERTICES
from fxh_data.motion.representation import FLAME_JOINTS, FLAME_MAX_EXP, FLAME_MAX_SHAPE
from fxh_data.prepare.synth import RATE, LayoutOptions, _grid_face, _openness, _Speech, _wav_at

LIVELINK_SUBJECTS = ("Evans_iPhone", "Maya_iPad", "Tomas_iPhone", "Aiko_iPhone", "Rui_iPad", "Nadia_iPhone")
LIVELINK_TIMECODE_FPS, LIVELINK_STEP = 60, 2  # a 60 fps timecode, rows 2 frames apart: 30 rows a second
LIVELINK_ROWS_PER_S = LIVELINK_TIMECODE_FPS // LIVELINK_STEP
ARKIT_TABLE_SUBJECTS = ("P01", "P02", "P03", "P04", "P05", "P06")
ARKIT_TABLE_FPS = 25
ARKIT_TABLE_CHANNELS = "arkit52.txt"  # the channels file of the .npy in Live Link Face's order
ARKIT_TABLE_SHUFFLED = "shuffled_channels.txt"  # the one take whose columns are in another order
ARKIT_TABLE_HEADER = "subject,sequence,motion,channels,audio,fps,split"
ARTALK_RATE = 16_000
ARTALK_EXP, ARTALK_POSE = 100, 6  # a motion: exp_000…exp_099, global_rx/ry/rz, jaw_rx/ry/rz
RIG_GRID = (32, 28)  # rows × columns of the rig's face mesh (896 vertices)
RIG_WIDTH = 0.16  # metres across the face
RIG_AMPLITUDE = 0.006  # metres: a target's largest displacement (JawOpen's: twice it)
RIG_NEUTRAL = "generic_neutral_mesh.obj"  # ICT-FaceKit's name (fxh_data.motion.rig.ICT_NEUTRALS)
RIG_CONFIG = "vertex_indices.json"  # ICT-FaceKit's model config, its "expressions" the channels in order
FLAME_MODEL_FILE = "SYNTHETIC_flame2023.pkl"  # a FLAME-format model, labelled synthetic in its name
FLAME_FACES = 9976  # FLAME's triangle count
FLAME_PARENTS = (-1, 0, 1, 1, 1)  # FLAME's tree: global → neck → jaw, left eye, right eye
FLAME_ROOT = 4294967295  # the root's parent in a FLAME kintree_table (uint32 -1)
FLAME_POSEDIRS = 9 * (len(FLAME_JOINTS) - 1)
FLAME_PICKLE_PROTOCOL = 4  # arrays as raw bytes (protocol 2 inflates them half again as latin-1 text)


# --- ARKit-52 weights driven by speech --------------------------------------------------------------

def _index(name: str) -> int:
    return ARKIT52.index(name)


def arkit_weights(audio: np.ndarray, rate: int, frames: int, fps: int, rng: np.random.Generator) -> np.ndarray:
    """(frames, 52) float64 weights in ``ARKIT52``'s order, each in [0, 1], following ``audio``:
    the jaw and lower lip open with each frame's loudness, the lips close in its quiet, a blink
    (0.2 s) every 2–5 s, a slow brow motion, every other channel a small drift."""
    open_ = _openness(audio, rate, frames, fps)
    w = np.clip(rng.normal(0.02, 0.01, (frames, len(ARKIT52))), 0.0, 0.05)
    w[:, _index("JawOpen")] = 0.65 * open_
    w[:, _index("MouthClose")] = 0.3 * (1.0 - open_)
    w[:, _index("MouthFunnel")] = 0.25 * open_ ** 2
    for side in ("Left", "Right"):
        w[:, _index(f"MouthLowerDown{side}")] = 0.4 * open_
    blink = np.zeros(frames)
    at = rng.uniform(0.5, 2.0) * fps
    width = 0.2 * fps
    while at < frames:
        blink = np.maximum(blink, np.clip(1.0 - np.abs(np.arange(frames) - at) / (width / 2), 0.0, 1.0))
        at += rng.uniform(2.0, 5.0) * fps
    seconds = np.arange(frames) / fps
    brow = 0.12 + 0.08 * np.sin(2 * np.pi * 0.3 * seconds + rng.uniform(0, 2 * np.pi))
    for side in ("Left", "Right"):
        w[:, _index(f"EyeBlink{side}")] = 0.95 * blink
        w[:, _index(f"BrowOuterUp{side}")] = 0.6 * brow
    w[:, _index("BrowInnerUp")] = brow
    return np.clip(w, 0.0, 1.0)


def _cut(speech: _Speech, rng: np.random.Generator, seconds: float, fps: int, rate: int) -> tuple[int, np.ndarray]:
    """A sequence's frame count (about ``seconds``, ±15 %) and its audio at ``rate`` (up to a frame longer)."""
    t = max(2, int(round(seconds * fps * rng.uniform(0.85, 1.15))))
    return t, speech.cut(rng, t * rate // fps + int(rng.integers(0, rate // fps)))


def _counted(opts: LayoutOptions, names: tuple[str, ...], layout: str) -> tuple[str, ...]:
    if not 1 <= opts.subjects <= len(names):
        raise UsageError(f"the {layout} layout has up to {len(names)} subjects; asked for {opts.subjects}")
    return names[:opts.subjects]


# --- Live Link Face takes ---------------------------------------------------------------------------

def live_link_csv(weights: np.ndarray, rotations: np.ndarray, start_frame: int, subframe: int) -> bytes:
    """A take's CSV as the app writes it: ``Timecode,BlendShapeCount``, the 52 names, the 9
    rotations; one row per (T, 52) weight and (T, 9) rotation (radians), the timecode
    ``HH:MM:SS:FF.fff`` on a 60 fps clock from ``start_frame``, rows ``LIVELINK_STEP`` frames apart,
    ``subframe`` (0–999) the .fff."""
    rate = LIVELINK_TIMECODE_FPS
    lines = [",".join(("Timecode", "BlendShapeCount", *ARKIT52, *LIVE_LINK_ROTATIONS))]
    count = len(ARKIT52) + len(LIVE_LINK_ROTATIONS)
    for t, (w, r) in enumerate(zip(weights, rotations, strict=True)):
        n = start_frame + t * LIVELINK_STEP
        tc = f"{n // (rate * 3600):02d}:{n // (rate * 60) % 60:02d}:{n // rate % 60:02d}:{n % rate:02d}.{subframe:03d}"
        lines.append(",".join((tc, str(count), *(f"{x:.8f}" for x in (*w, *r)))))
    return ("\n".join(lines) + "\n").encode()


def livelink_files(opts: LayoutOptions) -> dict[str, bytes]:
    """Per subject and sentence a take folder ``<date>_S<NN>_1/`` holding ``S<NN>_1_<subject>.csv``
    and its recording ``S<NN>_1_<subject>.wav`` (44.1 kHz mono 16-bit, as the app's audio)."""
    speech = _Speech()
    files = {}
    for s_index, subject in enumerate(_counted(opts, LIVELINK_SUBJECTS, "livelink")):
        for sentence in sorted(set(opts.sentences)):
            rng = np.random.default_rng([opts.seed, s_index, sentence, 3000])
            t, audio = _cut(speech, rng, opts.seconds, LIVELINK_ROWS_PER_S, RATE)
            weights = arkit_weights(audio, RATE, t, LIVELINK_ROWS_PER_S, rng)
            seconds = np.arange(t)[:, None] / LIVELINK_ROWS_PER_S
            rotations = 0.04 * np.sin(2 * np.pi * rng.uniform(0.1, 0.4, 9) * seconds + rng.uniform(0, 6.3, 9))
            start = int(rng.integers(9, 18)) * 3600 * LIVELINK_TIMECODE_FPS + int(rng.integers(0, 216_000))
            stem = f"S{sentence:02d}_1_{subject}"
            folder = f"2026{s_index + 1:02d}{sentence:02d}_S{sentence:02d}_1"
            files[f"{folder}/{stem}.csv"] = live_link_csv(weights, rotations, start, int(rng.integers(0, 1000)))
            files[f"{folder}/{stem}.wav"] = _wav_at(audio, RATE)
    return files


# --- a table of ARKit-52 weights as .npy ------------------------------------------------------------

def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def arkit_table_files(opts: LayoutOptions) -> dict[str, bytes]:
    """``LIST.csv`` with a ``motion`` (T, 52) float32 ``.npy`` and its ``channels`` file per
    subject and sentence (``sentenceNN``), its recording under ``audio/``, its split (each
    subject's last sentence test, the one before val where it has three or more, the rest train:
    the table's ``given`` preset); the last row's columns in another order, named by its own
    channels file."""
    speech = _Speech()
    subjects = _counted(opts, ARKIT_TABLE_SUBJECTS, "arkit-table")
    sentences = sorted(set(opts.sentences))
    shuffled = tuple(np.random.default_rng([opts.seed, 4001]).permutation(ARKIT52))
    files = {ARKIT_TABLE_CHANNELS: ("\n".join(ARKIT52) + "\n").encode(),
             ARKIT_TABLE_SHUFFLED: ("\n".join(shuffled) + "\n").encode()}
    lines = [ARKIT_TABLE_HEADER]
    for s_index, subject in enumerate(subjects):
        for i, sentence in enumerate(sentences):
            split = _split_of(i, len(sentences))
            rng = np.random.default_rng([opts.seed, s_index, sentence, 4000])
            t, audio = _cut(speech, rng, opts.seconds, ARKIT_TABLE_FPS, RATE)
            weights = arkit_weights(audio, RATE, t, ARKIT_TABLE_FPS, rng).astype(np.float32)
            last = (subject, sentence) == (subjects[-1], sentences[-1])
            names = ARKIT_TABLE_SHUFFLED if last else ARKIT_TABLE_CHANNELS
            if last:
                weights = weights[:, [ARKIT52.index(n) for n in shuffled]]
            seq = f"sentence{sentence:02d}"
            files[f"motion/{subject}_{seq}.npy"] = _npy(weights)
            files[f"audio/{subject}_{seq}.wav"] = _wav_at(audio, RATE)
            lines.append(f"{subject},{seq},motion/{subject}_{seq}.npy,{names},audio/{subject}_{seq}.wav,"
                         f"{ARKIT_TABLE_FPS},{split}")
    files["LIST.csv"] = ("\n".join(lines) + "\n").encode()
    return files


def _split_of(i: int, n: int) -> str:
    """The split of the i-th of n recordings: the last test, the one before val where there are
    three or more, the rest train."""
    return "test" if i == n - 1 and n > 1 else "val" if i == n - 2 and n > 2 else "train"


# --- ARTalk's layout ----------------------------------------------------------------------------------

def artalk_files(opts: LayoutOptions) -> dict[str, bytes]:
    """``metadata.json`` in the maintainer's splits form ({split: [[clip, seq_length]]}: the last
    clip test, the one before val where there are three or more), ``audios/<clip>.wav`` (16 kHz),
    ``motions/<clip>.npy`` (T, 106) float32 at 25 fps: ``exp`` following the audio, the head's and
    the jaw's rotation (radians; the jaw opens with the loudness)."""
    import soxr

    speech = _Speech()
    speech.x = soxr.resample(speech.x, RATE, ARTALK_RATE, quality="VHQ")
    clips = opts.subjects * len(set(opts.sentences))
    meta: dict[str, list] = {split: [] for split in ARTALK_SPLITS}
    files = {}
    basis = np.random.default_rng([opts.seed, 5001]).normal(0.0, 0.3, (3, ARTALK_EXP))  # exp directions
    for i in range(clips):
        rng = np.random.default_rng([opts.seed, i, 5000])
        t, audio = _cut(speech, rng, opts.seconds, ARTALK_FPS, ARTALK_RATE)
        open_ = _openness(audio, ARTALK_RATE, t, ARTALK_FPS)
        seconds = np.arange(t)[:, None] / ARTALK_FPS
        slow = np.sin(2 * np.pi * rng.uniform(0.1, 0.5, 2) * seconds + rng.uniform(0, 6.3, 2))
        exp = np.concatenate([open_[:, None] * 2.0, slow], axis=1) @ basis + rng.normal(0, 0.02, (t, ARTALK_EXP))
        head = 0.05 * np.sin(2 * np.pi * rng.uniform(0.1, 0.3, 3) * seconds + rng.uniform(0, 6.3, 3))
        jaw = np.stack([0.25 * open_, np.zeros(t), np.zeros(t)], axis=1)
        name = f"clip_{i:03d}"
        files[f"motions/{name}.npy"] = _npy(np.concatenate([exp, head, jaw], axis=1).astype(np.float32))
        files[f"audios/{name}.wav"] = _wav_at(audio, ARTALK_RATE)
        meta[_split_of(i, clips)].append([name, t])
    files["metadata.json"] = json.dumps(meta).encode()
    return files


# --- an ARKit-52 blendshape rig (ICT-FaceKit's folder of OBJs) ---------------------------------------

# A channel's target: where on the face (x, y in [-1, 1], x the face's own left, y up), how far
# around (in those units) and which way (x outwards for a sided channel, y up, z forwards); a
# ``None`` centre: the jaw, everything below the mouth line moving with the chin.
_PARTS = {"Eye": (0.35, 0.25), "Brow": (0.35, 0.55), "Cheek": (0.45, -0.05), "Nose": (0.12, 0.05),
          "Mouth": (0.25, -0.4), "Jaw": (0.0, -0.75), "Tongue": (0.0, -0.45)}
_MOVES = {  # a channel name's word (or part and word) → (its own centre or None for the part's, radius, direction)
    "Blink": ((0.35, 0.3), 0.15, (0.0, -1.0, 0.0)), "Squint": ((0.35, 0.16), 0.12, (0.0, 0.6, 0.0)),
    "Wide": ((0.35, 0.38), 0.1, (0.0, 0.8, 0.2)), "LookUp": (None, 0.07, (0.0, 0.4, 0.0)),
    "LookDown": (None, 0.07, (0.0, -0.4, 0.2)), "LookIn": (None, 0.12, (-0.4, 0.0, 0.0)),
    "LookOut": (None, 0.12, (0.4, 0.0, 0.2)), "CheekSquint": (None, 0.25, (0.0, 0.6, 0.2)),
    "Forward": (None, 0.5, (0.0, 0.0, 1.0)), "Close": ((0.0, -0.43), 0.12, (0.0, 0.7, 0.0)),
    "Funnel": ((0.0, -0.4), 0.3, (0.0, -0.3, 0.6)), "Pucker": ((0.0, -0.4), 0.12, (0.0, 0.0, 1.0)),
    "Smile": (None, 0.2, (0.5, 0.8, 0.0)), "Frown": (None, 0.2, (0.2, -0.8, 0.0)),
    "Dimple": ((0.32, -0.4), 0.12, (0.3, 0.0, -0.6)), "Stretch": (None, 0.3, (1.0, -0.2, 0.0)),
    "RollLower": ((0.0, -0.48), 0.15, (0.0, 0.3, -0.8)), "RollUpper": ((0.0, -0.32), 0.15, (0.0, -0.3, -0.8)),
    "ShrugLower": ((0.0, -0.65), 0.25, (0.0, 0.6, 0.2)), "ShrugUpper": ((0.0, -0.33), 0.2, (0.0, 0.5, 0.0)),
    "Press": ((0.15, -0.4), 0.12, (0.0, 0.0, -0.5)), "LowerDown": ((0.12, -0.47), 0.15, (0.0, -0.8, 0.0)),
    "UpperUp": ((0.12, -0.33), 0.15, (0.0, 0.8, 0.0)), "Down": (None, 0.25, (0.0, -0.7, 0.0)),
    "InnerUp": ((0.0, 0.5), 0.25, (0.0, 0.8, 0.0)), "OuterUp": ((0.5, 0.55), 0.2, (0.0, 0.8, 0.0)),
    "Puff": (None, 0.3, (0.3, 0.0, 1.0)), "Sneer": (None, 0.12, (0.0, 0.6, 0.2)),
    "Out": ((0.0, -0.45), 0.08, (0.0, -0.3, 1.0)), "Open": (None, 0.0, (0.0, -2.0, -0.3)),
}
_CHANNEL = re.compile(r"^(Eye|Brow|Cheek|Nose|Mouth|Jaw|Tongue)(.*?)(Left|Right)?$")


def rig_target(name: str, neutral: np.ndarray) -> np.ndarray:
    """(V, 3) delta of channel ``name`` (one of ``ARKIT52``) on the face ``neutral`` (V, 3)
    metres: a smooth bump of up to ``RIG_AMPLITUDE`` around the part it names, moving the way it
    names; JawOpen moves everything below the mouth line down (twice that at the chin)."""
    part, word, side = _CHANNEL.match(name).groups()
    sign = {"Left": 1.0, "Right": -1.0, None: 0.0}[side]
    if word:
        centre, radius, move = _MOVES.get(part + word, _MOVES.get(word))
        cx, cy = centre if centre is not None else _PARTS[part]
        cx *= sign  # a sided channel's own side; the middle of the face for the others
    else:  # JawLeft, MouthRight…: the part, most on the side it names, moves towards that side
        (cx, cy), radius, move = (0.2 * sign, _PARTS[part][1]), 0.35, (1.0, 0.0, 0.0)
    lo, hi = neutral.min(0), neutral.max(0)
    xy = 2 * (neutral[:, :2] - lo[:2]) / (hi[:2] - lo[:2]) - 1  # [-1, 1] across the face
    if word == "Open":
        falloff = np.clip((-0.3 - xy[:, 1]) / 0.7, 0.0, 1.0)  # 0 at the mouth line, 1 at the chin
    else:
        falloff = np.exp(-((xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2) / (2 * radius ** 2))
    direction = np.array([move[0] * (sign if side else 1.0), move[1], move[2]])  # x: outwards, or to the side
    return (RIG_AMPLITUDE * falloff[:, None] * direction[None]).astype(np.float64)


def arkit_rig_files(opts: LayoutOptions) -> dict[str, bytes]:
    """ICT-FaceKit's folder form: ``generic_neutral_mesh.obj``, one ``<channel>.obj`` per ARKit-52
    name (the neutral plus that channel's target: ``rig_target``), ``vertex_indices.json`` listing
    the channels in Live Link Face's order as ICT's config lists its expressions. ``opts.seed``
    varies the face's proportions."""
    base, faces = _grid_face(*RIG_GRID, RIG_WIDTH)
    rng = np.random.default_rng([opts.seed, 6000])
    neutral = base * (1.0 + 0.04 * rng.standard_normal(3))

    def obj(verts: np.ndarray) -> bytes:
        buf = io.BytesIO()
        write_obj(buf, verts, faces)
        return buf.getvalue()

    files = {RIG_NEUTRAL: obj(neutral), RIG_CONFIG: json.dumps({"expressions": list(ARKIT52)}, indent=1).encode()}
    for name in ARKIT52:
        files[f"{name}.obj"] = obj(neutral + rig_target(name, neutral))
    return files


# --- a FLAME-format model pickle ------------------------------------------------------------------

class _CscPickle:
    """A (rows, columns) matrix that pickles as scipy's ``csc_matrix`` does (module
    ``scipy.sparse._csc``; protocol ≥ 2: its class, NEWOBJ, its ``__dict__`` ``_shape``,
    ``maxprint``, ``indptr``, ``indices``, ``data``), without scipy."""

    def __init__(self, dense: np.ndarray) -> None:
        rows, cols = dense.shape
        nz = [np.flatnonzero(dense[:, c]) for c in range(cols)]
        self.state = {"_shape": (rows, cols), "maxprint": 50,
                      "indptr": np.cumsum([0] + [len(n) for n in nz]).astype(np.int32),
                      "indices": np.concatenate(nz).astype(np.int32),
                      "data": np.concatenate([dense[n, c] for c, n in enumerate(nz)]).astype(np.float64)}


_CSC_CLASS = ("scipy.sparse._csc", "csc_matrix")  # where scipy's csc_matrix class lives (scipy ≥ 1.8)


class _Pickler(pickle._Pickler):
    """The pure-Python pickler, writing a ``_CscPickle`` as it writes scipy's (``save_global`` then
    ``save_reduce`` of ``copyreg.__newobj__``), the class memoised under ``_CSC_CLASS``."""

    def save(self, obj, save_persistent_id=True):
        if not isinstance(obj, _CscPickle):
            return super().save(obj, save_persistent_id)
        if id(_CSC_CLASS) in self.memo:
            self.write(self.get(self.memo[id(_CSC_CLASS)][0]))
        else:
            module, name = _CSC_CLASS
            if self.proto >= 4:
                self.save(module)
                self.save(name)
                self.write(pickle.STACK_GLOBAL)
            else:
                self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode())
            self.memoize(_CSC_CLASS)
        self.save(())
        self.write(pickle.NEWOBJ)
        self.memoize(obj)
        self.save(obj.state)
        self.write(pickle.BUILD)


def synthetic_flame(seed: int = 0) -> dict:
    """A SYNTHETIC FLAME-format model (not FLAME): the real arrays' names and shapes (``v_template``
    (5023, 3), ``shapedirs`` (5023, 3, 400): 300 shape then 100 expression directions, ``posedirs``
    (5023, 3, 36), ``J_regressor`` (5, 5023) dense here, ``weights`` (5023, 5), ``kintree_table``
    (2, 5), ``f`` (9976, 3)), random bases, lbs weights and a joint regressor per region (eyes,
    jaw, the rest of the head), metres."""
    rng = np.random.default_rng(seed)
    v, joints = FLAME_VERTICES, len(FLAME_PARENTS)
    template = rng.normal(0, 0.05, (v, 3)) + [0.0, -0.02, 0.1]
    region = np.zeros(v, dtype=int)  # which joint a vertex mostly follows
    region[:2000], region[2000:2100], region[2100:2200] = 1, 3, 4
    region[2200:3500] = 2
    weights = np.zeros((v, joints))
    weights[np.arange(v), region] = rng.uniform(0.5, 1.0, v)
    parent = np.maximum(np.array(FLAME_PARENTS), 0)[region]  # and partly its parent (the root: itself)
    weights[np.arange(v), parent] += rng.uniform(0.0, 0.5, v)
    weights /= weights.sum(axis=1, keepdims=True)
    regressor = np.zeros((joints, v))
    for j in range(joints):
        members = rng.choice(np.flatnonzero(region == j), 24, replace=False)
        regressor[j, members] = rng.dirichlet(np.ones(24))
    return {
        "v_template": template,
        "shapedirs": rng.normal(0, 1e-3, (v, 3, FLAME_MAX_SHAPE + FLAME_MAX_EXP)),
        "posedirs": rng.normal(0, 1e-3, (v, 3, FLAME_POSEDIRS)),
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": np.array([[FLAME_ROOT, *FLAME_PARENTS[1:]], list(range(joints))], dtype=np.int64),
        "f": rng.integers(0, v, (FLAME_FACES, 3)).astype(np.uint32),
        "bs_style": "lbs", "bs_type": "lrotmin",
    }


def flame_pickle(model: dict, protocol: int = FLAME_PICKLE_PROTOCOL) -> bytes:
    """``model`` (``synthetic_flame``'s form) as a flame2023-style pickle: numpy arrays, its
    ``J_regressor`` a scipy ``csc_matrix`` as today's scipy pickles one (read back by smplx with
    scipy, by ``load_flame`` without)."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=protocol).dump(dict(model, J_regressor=_CscPickle(np.asarray(model["J_regressor"]))))
    return buf.getvalue()


def flame_model_files(opts: LayoutOptions) -> dict[str, bytes]:
    """``SYNTHETIC_flame2023.pkl``: ``synthetic_flame(opts.seed)`` as ``flame_pickle`` writes it."""
    return {FLAME_MODEL_FILE: flame_pickle(synthetic_flame(opts.seed))}
