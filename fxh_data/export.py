"""Export a prepared dataset to the layout the field's trainers read (FaceFormer, CodeTalker,
SelfTalk, FaceXHuBERT, FaceDiffuser):

    wav/<name>.wav            16 kHz mono, 32-bit float (exactly the shard's samples)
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

Frames are written at the dataset's rate. FaceFormer's VOCASET loader halves the rate itself
(``[::2]`` on each .npy), so for it prepare at 60 fps (``prepare --from vocaset --fps 60``).
"""

from __future__ import annotations

import io
import os
import pickle
import shutil

import numpy as np

from .assets import ROOT as ASSETS
from .io.atomic import write_bytes
from .reader import PreparedDataset

NAMINGS = ("faceXhubert", "codetalker", "vocaset")


def export_name(subject: str, sequence: str, sentence: int, naming: str) -> str:
    if naming == "codetalker":
        return f"{subject}_{sequence}"
    if naming == "vocaset":
        return f"{subject}_sentence{sentence:02d}"
    return f"{subject}_{sentence:02d}"


def export_faceformer(dataset: str, out: str, naming: str | None = None, keys: list[str] | None = None,
                      progress: bool = True) -> dict:
    """Write the layout into ``out``; returns counts. Files are written atomically. ``naming``:
    default ``vocaset`` for VOCASET data, ``faceXhubert`` otherwise."""
    import soundfile as sf
    import trimesh

    from .progress import bar

    ds = PreparedDataset(dataset)
    naming = naming or ("vocaset" if ds.manifest["default_split"] == "vocaset" else "faceXhubert")
    if naming not in NAMINGS:
        raise ValueError(f"unknown naming {naming!r}; choose one of {', '.join(NAMINGS)}")
    keys = keys or ds.keys()
    if naming == "codetalker":
        keys = [k for k in keys if ds[k].emotion == 1]
    for sub in ("wav", "vertices_npy", "templates", "regions"):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    for key in bar(iterable=keys, desc="export", unit="seq", disable=not progress):
        s = ds[key]
        name = export_name(s.subject, s.meta["sequence"], s.sentence, naming)
        buf = io.BytesIO()
        sf.write(buf, np.asarray(s.audio, np.float32), ds.manifest["sample_rate"], subtype="FLOAT", format="WAV")
        write_bytes(os.path.join(out, "wav", name + ".wav"), buf.getvalue())
        verts = np.ascontiguousarray(s.vertices, np.float32).reshape(len(s.vertices), -1)
        buf = io.BytesIO()
        np.save(buf, verts, allow_pickle=False)
        write_bytes(os.path.join(out, "vertices_npy", name + ".npy"), buf.getvalue())
    templates = {subject: np.asarray(ds.template(subject), np.float32) for subject in ds.subjects}
    # Written for their loaders (pickle.load); fxh reads it back only through fxh_data.io.safe_pickle.
    write_bytes(os.path.join(out, "templates.pkl"), pickle.dumps(templates, protocol=4))
    first = ds.subjects[0]
    topology = "BIWI" if ds.manifest["vertices"] == 23370 else "topology"
    ply = trimesh.Trimesh(templates[first].astype(np.float64), ds.faces, process=False).export(file_type="ply")
    write_bytes(os.path.join(out, "templates", f"{topology}.ply"), ply)
    if ds.manifest["vertices"] == 23370:
        for region in ("lve", "fdd"):
            shutil.copyfile(os.path.join(ASSETS, "biwi_regions", f"{region}.txt"),
                            os.path.join(out, "regions", f"{region}.txt"))
    return {"sequences": len(keys), "subjects": len(templates), "naming": naming, "out": out,
            "fps": ds.manifest["fps"]}
