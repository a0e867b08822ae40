"""Export a prepared dataset to the layout the field's trainers read (FaceFormer, CodeTalker,
SelfTalk, FaceXHuBERT, FaceDiffuser):

    wav/<name>.wav            16 kHz mono, the whole recording (``audio`` FULL: the upstream trainers
                              encode all of it and crop the features, docs/facts.md §9) or the span
                              aligned with the frames (ALIGNED: T frames own floor(T·16000/fps)
                              samples); 32-bit float by default (exactly the shard's samples), or
                              16/24-bit PCM (``wav_subtype``) for tools that read only PCM
    vertices_npy/<name>.npy   (T, 3V) float32, the dataset's normalised vertices
    templates.pkl             {subject: (V, 3) float32 normalised template}, for their loaders
    templates/<topology>.ply  the topology (first subject's normalised template, its faces)
    regions/lve.txt, fdd.txt  lip and upper-face vertex lists (BIWI topology)

Names follow the recipe: ``faceXhubert`` → ``F1_41`` (sentence id), ``codetalker`` →
``F2_e01`` (sequence name; emotional sequences only, as that protocol uses, since its loaders
read the sentence number off the last two characters), ``vocaset`` →
``FaceTalk_170728_03272_TA_sentence01`` (the default for VOCASET data; its loaders split the name
at ``_sentence``). Those trainers expect their own normalisation: prepare with ``--recipe
codetalker`` for FaceFormer/CodeTalker/SelfTalk, ``faceXhubert`` for FaceXHuBERT.

The trainers read their wavs with librosa or soundfile, which decode float and PCM alike; float
keeps every sample exact, while Python's standard ``wave`` module (and some older tools) reads
only PCM. PCM stores round(x · 2^(b−1)) in b bits, clipped to full scale: within half a step of
x (2^−16 for PCM_16, rounding noise about −101 dB re full scale; 2^−24 for PCM_24); samples at
or beyond full scale are clipped, and counted.

``trainer`` (``TRAINERS``) writes what one trainer's own code opens (docs/facts.md §11): its data
folder (``BIWI/`` or ``vocaset/``: FaceFormer's and CodeTalker's ``--dataset`` / ``data_root`` is
both that folder's name and a switch), its names and its template pickle (FaceXHuBERT's
``templates_scaled.pkl``).

Frames are written at the dataset's rate. FaceFormer's VOCASET loader halves the rate itself
(``[::2]`` on each .npy), so for it prepare at 60 fps (``prepare --from vocaset --fps 60``).

``fxh_data.exports.formats`` holds every format of ``fxh-data export``: this layout, and one
sequence (a sample or a prediction, in raw units) as a point cache (PC2/MDD) with its rest mesh,
one mesh per frame (OBJ/PLY) or a vertex animation texture (EXR).
"""

from __future__ import annotations

import io
import json
import os
import pickle
from dataclasses import dataclass

import numpy as np

from fxh_data.assets import ROOT as ASSETS
from fxh_data.corpora import BIWI_EMOTIONS
from fxh_data.corpora.biwi import BIWI_VERTICES
from fxh_data.dataset.reader import PreparedDataset, require_vertices
from fxh_data.errors import DatasetError, UsageError
from fxh_data.faults import crash_point
from fxh_data.io.atomic import write_bytes
from fxh_data.io.outdir import OutputFolder, inside
from fxh_data.prepare.stage import SYNTHETIC_MARKER

NAMINGS = ("faceXhubert", "codetalker", "vocaset")
FULL, ALIGNED = "full", "aligned"  # the wavs: the whole recording, or the span aligned with the frames
AUDIO_SPANS = (FULL, ALIGNED)
TEMPLATES_PKL = "templates.pkl"
LEFT_OUT = {"codetalker": "neutral sequences"}  # what a naming scheme leaves out, named in the summary
WAV_SUBTYPES = {"FLOAT": None, "PCM_24": 24, "PCM_16": 16}  # soundfile's subtype → bits of a PCM sample
DEFAULT_WAV_SUBTYPE = "FLOAT"
FACEFORMER = "faceformer"  # the whole dataset in the trainers' layout (export_faceformer)


@dataclass(frozen=True)
class LeftOut:
    """The samples a naming leaves out: how many, and what they are (``LEFT_OUT``)."""

    count: int
    what: str


@dataclass(frozen=True)
class LayoutWritten:
    """What ``export_faceformer`` wrote (``fxh-data export --json``): ``sequences`` of ``subjects``
    named by ``naming`` into ``folder`` (``out``, or the ``trainer``'s data folder inside it), the
    template pickle's name, the ``audio`` span, the rate (frames a second), the wavs' subtype, how
    many audio samples were clipped to PCM's full scale, and what the naming left out (None)."""

    format: str
    sequences: int
    subjects: int
    naming: str
    out: str
    folder: str
    trainer: str | None
    templates: str
    audio: str
    fps: int
    wav_subtype: str
    clipped_samples: int
    left_out: LeftOut | None


@dataclass(frozen=True)
class Trainer:
    """What one trainer's data loader opens (docs/facts.md §11): the data folder for each corpus
    (``BIWI`` or ``vocaset``; a corpus without one is refused), the naming, the template pickle,
    and the frame rate its VOCASET loader needs (it keeps every 2nd frame)."""

    folders: dict[str, str]  # "biwi" / "vocaset" → the folder's name, which is also the loader's switch
    namings: dict[str, str]
    templates: str
    vocaset_fps: int | None


_FACEFORMER_STYLE = Trainer({"biwi": "BIWI", "vocaset": "vocaset"}, {"biwi": "codetalker", "vocaset": "vocaset"},
                            TEMPLATES_PKL, 60)
TRAINERS = {"faceformer": _FACEFORMER_STYLE, "codetalker": _FACEFORMER_STYLE,
            "faceXhubert": Trainer({"biwi": "BIWI"}, {"biwi": "faceXhubert"}, "templates_scaled.pkl", None)}
VOCASET_TOPOLOGY = "FLAME_sample.ply"  # the name FaceFormer's and CodeTalker's renderers open under vocaset/templates/


def check_wav_subtype(subtype: str) -> None:
    if subtype not in WAV_SUBTYPES:
        raise UsageError(f"unknown wav subtype {subtype!r}; choose one of {', '.join(WAV_SUBTYPES)}")


def wav_bytes(audio: np.ndarray, rate: int, subtype: str = DEFAULT_WAV_SUBTYPE) -> tuple[bytes, int]:
    """(N,) float audio (full scale ±1) as WAV bytes in ``subtype``, and how many samples were
    clipped to full scale (PCM only). PCM is quantised here, not by libsndfile, which scales by
    2^(b−1) − 1 on writing but by 2^(b−1) on reading (a gain error of up to a step)."""
    import soundfile as sf

    check_wav_subtype(subtype)
    buf = io.BytesIO()
    bits = WAV_SUBTYPES[subtype]
    if bits is None:
        sf.write(buf, np.asarray(audio, np.float32), rate, subtype=subtype, format="WAV")
        return buf.getvalue(), 0
    full = 2 ** (bits - 1)
    steps = np.rint(np.asarray(audio, np.float64) * full)
    clipped = int(np.count_nonzero((steps < -full) | (steps > full - 1)))
    steps = np.clip(steps, -full, full - 1)
    # libsndfile writes 16-bit PCM from int16 as is and 24-bit PCM from an int32's top 24 bits
    pcm = steps.astype(np.int16) if bits == 16 else steps.astype(np.int32) << (32 - bits)
    sf.write(buf, pcm, rate, subtype=subtype, format="WAV")
    return buf.getvalue(), clipped


def export_name(subject: str, sequence: str, sentence: int, naming: str) -> str:
    if naming == "codetalker":
        return f"{subject}_{sequence}"
    if naming == "vocaset":
        return f"{subject}_sentence{sentence:02d}"
    return f"{subject}_{sentence:02d}"


def export_faceformer(dataset: str, out: str, naming: str | None = None, keys: list[str] | None = None,
                      progress: bool = True, wav_subtype: str = DEFAULT_WAV_SUBTYPE, audio: str = FULL,
                      trainer: str | None = None) -> LayoutWritten:
    """Write the layout into ``out``; returns what was written (``LayoutWritten``). Files
    are written atomically. ``naming``: default ``vocaset`` for VOCASET data, ``faceXhubert``
    otherwise. ``wav_subtype``: a key of ``WAV_SUBTYPES``. ``audio``: FULL (the whole recording)
    or ALIGNED (the frames' span). ``trainer``: a key of ``TRAINERS``, which sets the data folder
    inside ``out``, the naming and the template pickle's name. ``out`` must be new, empty or an
    earlier export (its ``.fxh-export`` marker lists the files it wrote; those an earlier export
    wrote and this one does not are removed)."""
    if inside(out, dataset) or inside(dataset, out):
        raise DatasetError(f"-o {out}: an export must not lie inside the dataset {dataset} (nor hold it)")
    if audio not in AUDIO_SPANS:
        raise UsageError(f"unknown audio span {audio!r}; choose one of {', '.join(AUDIO_SPANS)}")
    ds = PreparedDataset(dataset)
    require_vertices(ds, "export --format faceformer")
    layout = _layout_for(ds, dataset, naming, trainer)
    naming = layout["naming"]
    check_wav_subtype(wav_subtype)
    keys = keys or ds.keys()
    offered = len(keys)
    if naming == "codetalker":
        keys = [k for k in keys if ds.emotions[ds.record(k).emotion] == BIWI_EMOTIONS[1]]
    else:
        unnamed = [k for k in keys if ds.record(k).sentence is None]
        if unnamed:
            raise DatasetError(f"{dataset}: sample {unnamed[0]} has no sentence id, which the {naming} naming puts "
                               "in its file names")
    names = {key: export_name(ds.record(key).subject, ds.record(key).sequence, ds.record(key).sentence, naming)
             for key in keys}
    root, topology = layout["folder"], layout["topology"]
    regions = ["lve", "fdd"] if ds.manifest.vertices == BIWI_VERTICES else []
    files = [f"{d}/{n}.{ext}" for n in names.values() for d, ext in (("wav", "wav"), ("vertices_npy", "npy"))]
    files += [layout["templates"], f"templates/{topology}.ply"] + [f"regions/{r}.txt" for r in regions]
    if ds.manifest.synthetic:  # the label travels: prepare --from faceformer reads it back
        files.append(SYNTHETIC_MARKER)
    planned = [os.path.join(root, f) if root else f for f in files]
    with OutputFolder(out, "export") as folder:
        previous = set(((folder.previous or {}).get("request") or {}).get("files", []))
        request = {"dataset": os.path.abspath(dataset), "naming": naming, "wav_subtype": wav_subtype, "audio": audio,
                   "trainer": trainer}
        # Claimed before writing: a run killed midway leaves no file the marker does not list.
        folder.write_marker({**request, "files": sorted(previous | set(planned))})
        data = os.path.join(out, root) if root else out
        clipped = _write_layout(ds, data, names, layout, regions, wav_subtype, audio, progress)
        if ds.manifest.synthetic:
            write_bytes(os.path.join(data, SYNTHETIC_MARKER), json.dumps(
                {"synthetic": True, "exported_from": os.path.abspath(dataset),
                 "note": "exported by fxh from a dataset prepared from a SYNTHETIC corpus"}, indent=1).encode())
        for rel in sorted(previous - set(planned)):  # an earlier export's, not rewritten
            path = os.path.join(out, rel)
            if os.path.isfile(path):
                os.remove(path)
        folder.write_marker({**request, "files": sorted(planned)})
    left_out = LeftOut(offered - len(keys), LEFT_OUT[naming]) if offered > len(keys) else None
    return LayoutWritten(FACEFORMER, len(keys), len(ds.subjects), naming, out, data, trainer, layout["templates"],
                         audio, ds.manifest.fps, wav_subtype, clipped, left_out)


def _layout_for(ds: PreparedDataset, dataset: str, naming: str | None, trainer: str | None) -> dict:
    """The data folder inside the export ('' for none), naming, template pickle and topology file
    name: ``trainer``'s (``TRAINERS``) or the plain layout's."""
    vocaset = ds.manifest.default_split == "vocaset"
    corpus = "vocaset" if vocaset else "biwi" if ds.manifest.vertices == BIWI_VERTICES else None
    if trainer is None:
        naming = naming or ("vocaset" if vocaset else "faceXhubert")
        if naming not in NAMINGS:
            raise UsageError(f"unknown naming {naming!r}; choose one of {', '.join(NAMINGS)}")
        return {"folder": "", "naming": naming, "templates": TEMPLATES_PKL,
                "topology": "BIWI" if corpus == "biwi" else "topology"}
    if trainer not in TRAINERS:
        raise UsageError(f"unknown trainer {trainer!r}; choose one of {', '.join(TRAINERS)}")
    rules = TRAINERS[trainer]
    if corpus not in rules.folders:
        known = " or ".join(f"{c} data (folder {f}/)" for c, f in rules.folders.items())
        raise DatasetError(f"{dataset}: {trainer}'s data loader reads only {known}, and this dataset is neither "
                           f"({ds.manifest.vertices} vertices, split preset {ds.manifest.default_split}); "
                           "export without --for")
    if naming is not None and naming != rules.namings[corpus]:
        raise UsageError(f"--for {trainer} names the files as {rules.namings[corpus]} does; "
                         f"leave out --naming {naming}")
    if corpus == "vocaset" and ds.manifest.fps != rules.vocaset_fps:
        raise DatasetError(f"{dataset}: {ds.manifest.fps} fps, but {trainer}'s VOCASET loader keeps every 2nd "
                           f"frame of what it reads, expecting {rules.vocaset_fps} fps: prepare with --fps "
                           f"{rules.vocaset_fps}")
    return {"folder": rules.folders[corpus], "naming": rules.namings[corpus], "templates": rules.templates,
            "topology": "BIWI" if corpus == "biwi" else VOCASET_TOPOLOGY[:-len(".ply")]}


def _write_layout(ds: PreparedDataset, out: str, names: dict[str, str], layout: dict, regions: list[str],
                  wav_subtype: str, audio: str, progress: bool) -> int:
    """Write the layout's files into ``out``: ``names`` maps each sample key to its export name;
    ``layout`` is ``_layout_for``'s. Returns the count of audio samples clipped to full scale."""
    import trimesh

    from fxh_data.progress import bar

    def put(rel: str, data: bytes) -> None:
        write_bytes(os.path.join(out, rel), data)

    for sub in ("wav", "vertices_npy", "templates", "regions"):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    clipped = 0
    for key, name in bar(iterable=names.items(), desc="export", unit="seq", disable=not progress):
        s = ds[key]
        wav, n_clipped = wav_bytes(s.audio_full if audio == FULL else s.audio, ds.manifest.sample_rate, wav_subtype)
        clipped += n_clipped
        put(f"wav/{name}.wav", wav)
        verts = np.ascontiguousarray(s.vertices, np.float32).reshape(len(s.vertices), -1)
        buf = io.BytesIO()
        np.save(buf, verts, allow_pickle=False)
        put(f"vertices_npy/{name}.npy", buf.getvalue())
        crash_point("export")
    templates = {subject: np.asarray(ds.template(subject), np.float32) for subject in ds.subjects}
    # Written for their loaders (pickle.load); fxh reads it back only through fxh_data.io.safe_pickle.
    put(layout["templates"], pickle.dumps(templates, protocol=4))
    first = ds.subjects[0]
    ply = trimesh.Trimesh(templates[first].astype(np.float64), ds.faces, process=False).export(file_type="ply")
    put(f"templates/{layout['topology']}.ply", ply)
    for region in regions:
        with open(os.path.join(ASSETS, "biwi_regions", f"{region}.txt"), "rb") as f:
            put(f"regions/{region}.txt", f.read())
    return clipped
