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

import numpy as np

from .assets import ROOT as ASSETS
from .corpora.biwi import BIWI_VERTICES
from .faults import crash_point
from .io.atomic import write_bytes
from .errors import DatasetError
from .io.outdir import OutputFolder, inside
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
    default ``vocaset`` for VOCASET data, ``faceXhubert`` otherwise. ``out`` must be new, empty
    or an earlier export (its ``.fxh-export`` marker lists the files it wrote; those an earlier
    export wrote and this one does not are removed)."""
    if inside(out, dataset) or inside(dataset, out):
        raise DatasetError(f"-o {out}: an export must not lie inside the dataset {dataset} (nor hold it)")
    ds = PreparedDataset(dataset)
    naming = naming or ("vocaset" if ds.manifest["default_split"] == "vocaset" else "faceXhubert")
    if naming not in NAMINGS:
        raise ValueError(f"unknown naming {naming!r}; choose one of {', '.join(NAMINGS)}")
    keys = keys or ds.keys()
    if naming == "codetalker":
        keys = [k for k in keys if ds[k].emotion == 1]
    names = {key: export_name(ds[key].subject, ds[key].meta["sequence"], ds[key].sentence, naming) for key in keys}
    topology = "BIWI" if ds.manifest["vertices"] == BIWI_VERTICES else "topology"
    regions = ["lve", "fdd"] if ds.manifest["vertices"] == BIWI_VERTICES else []
    planned = [f"{d}/{n}.{ext}" for n in names.values() for d, ext in (("wav", "wav"), ("vertices_npy", "npy"))]
    planned += ["templates.pkl", f"templates/{topology}.ply"] + [f"regions/{r}.txt" for r in regions]
    with OutputFolder(out, "export") as folder:
        previous = set(((folder.previous or {}).get("request") or {}).get("files", []))
        request = {"dataset": os.path.abspath(dataset), "naming": naming}
        # Claimed before writing: a run killed midway leaves no file the marker does not list.
        folder.write_marker({**request, "files": sorted(previous | set(planned))})
        _write_layout(ds, out, names, topology, regions, progress)
        for rel in sorted(previous - set(planned)):  # an earlier export's, not rewritten
            path = os.path.join(out, rel)
            if os.path.isfile(path):
                os.remove(path)
        folder.write_marker({**request, "files": sorted(planned)})
    return {"sequences": len(keys), "subjects": len(ds.subjects), "naming": naming, "out": out,
            "fps": ds.manifest["fps"]}


def _write_layout(ds: PreparedDataset, out: str, names: dict[str, str], topology: str, regions: list[str],
                  progress: bool) -> None:
    """Write the layout's files: ``names`` maps each sample key to its export name."""
    import soundfile as sf
    import trimesh

    from .progress import bar

    def put(rel: str, data: bytes) -> None:
        write_bytes(os.path.join(out, rel), data)

    for sub in ("wav", "vertices_npy", "templates", "regions"):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    for key, name in bar(iterable=names.items(), desc="export", unit="seq", disable=not progress):
        s = ds[key]
        buf = io.BytesIO()
        sf.write(buf, np.asarray(s.audio, np.float32), ds.manifest["sample_rate"], subtype="FLOAT", format="WAV")
        put(f"wav/{name}.wav", buf.getvalue())
        verts = np.ascontiguousarray(s.vertices, np.float32).reshape(len(s.vertices), -1)
        buf = io.BytesIO()
        np.save(buf, verts, allow_pickle=False)
        put(f"vertices_npy/{name}.npy", buf.getvalue())
        crash_point("export")
    templates = {subject: np.asarray(ds.template(subject), np.float32) for subject in ds.subjects}
    # Written for their loaders (pickle.load); fxh reads it back only through fxh_data.io.safe_pickle.
    put("templates.pkl", pickle.dumps(templates, protocol=4))
    first = ds.subjects[0]
    ply = trimesh.Trimesh(templates[first].astype(np.float64), ds.faces, process=False).export(file_type="ply")
    put(f"templates/{topology}.ply", ply)
    for region in regions:
        with open(os.path.join(ASSETS, "biwi_regions", f"{region}.txt"), "rb") as f:
            put(f"regions/{region}.txt", f.read())
