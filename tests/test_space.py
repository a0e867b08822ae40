"""Declared space (issue 19, item 2): a centimetre y-up mesh declared in a table (or by flags) is
recorded in the manifest, named by inspect and fxh-eval, scaled to metres for glTF, stood upright
for Blender, left unrotated by the codetalker recipe; the ``none`` recipe keeps raw units exactly;
a row declaring another space than its subject's is skipped in one line."""

import csv
import json
import os

import numpy as np
from kit import frames_around, noise_audio, obj_bytes, small_face, wav_bytes

from fxh_cli.data import main as data_main
from fxh_cli.evaluate import _table
from fxh_data.corpora import PI_ABOUT_X, CorpusSpace
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.records import Counts, Manifest, Normalisation, Provenance, SubjectEntry, TemplatesEntry
from fxh_data.exports.animation import blender_import, dataset_space, dataset_units
from fxh_data.exports.vat import to_gltf
from fxh_data.prepare.normalize import SubjectStats, surface_area
from fxh_data.prepare.pipeline import PrepareOptions, prepare
from fxh_model.evaluation.evaluate import baseline_predictors, score

FPS = 25
CM_SPACE = {"units": "cm", "metres": 0.01, "up": "Y", "front": "Z"}


def _centimetre_table(root: str, cells: dict[str, str], extra_row: dict[str, str] | None = None) -> tuple:
    """One subject S1 (a face ~10 cm across, y up), three .npy sequences (train, train, test)."""
    template, faces = small_face(seed=4, n=20)
    template = template / 10.0  # small_face's mm-like values as centimetres
    os.makedirs(f"{root}/audio")
    with open(f"{root}/template.obj", "wb") as f:
        f.write(obj_bytes(template, faces))
    rows, frames = [], {}
    for i, split in enumerate(("train", "train", "test")):
        seq = f"s{i}"
        frames[seq] = (frames_around(template, 8, seed=i) * np.float32(1)).astype(np.float32)
        np.save(f"{root}/{seq}.npy", frames[seq])
        with open(f"{root}/audio/{seq}.wav", "wb") as f:
            f.write(wav_bytes((noise_audio(8 / FPS, 16000, seed=i) * 20000).astype(np.int16), 16000))
        rows.append({"subject": "S1", "sequence": seq, "frames": f"{seq}.npy", "audio": f"audio/{seq}.wav",
                     "template": "template.obj", "fps": FPS, "split": split, **cells})
    if extra_row:
        rows.append({**rows[0], "sequence": "s9", **extra_row})
    with open(f"{root}/list.csv", "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return f"{root}/list.csv", template, faces, frames


def test_a_centimetre_y_up_table_is_recorded_named_and_left_unrotated_by_codetalker(tmp_path, capsys):
    table, template, faces, frames = _centimetre_table(str(tmp_path / "c"), {"units": "cm", "up": "+y",
                                                                             "front": "+z"})
    out = str(tmp_path / "ds")
    m = prepare([table], out, PrepareOptions(corpus="table", recipe="codetalker", progress=False)).manifest
    assert m.space == CM_SPACE and m.subjects["S1"].space == CM_SPACE
    stats = m.normalisation.subjects["S1"]
    assert stats["rotation"] == [[0, 1], [1, 1], [2, 1]] and stats["rotate_pi_about_x"] is False
    t = np.asarray(PreparedDataset(out).template("S1", raw=True), np.float64)
    np.testing.assert_allclose(stats["mean"], t.mean(0), rtol=0, atol=1e-12)  # not (x, −y, −z)
    ds = PreparedDataset(out)
    s = ds["S1_S_s2"]
    raw = frames["s2"].astype(np.float64)
    expected = (raw - raw.mean(1, keepdims=True)) / np.sqrt(surface_area(raw, faces))[:, None, None]
    np.testing.assert_allclose(s.vertices, expected, rtol=0, atol=1e-6)  # unrotated
    assert data_main(["validate", out]) == 0
    capsys.readouterr()

    # glb metres = cm / 100; Blender: y up, looking along +z → Forward -Z, Up Y
    space = dataset_space(ds.manifest, "S1")
    np.testing.assert_array_equal(to_gltf(space), np.eye(3) * 0.01)
    assert blender_import(space) == {"forward": "-Z", "up": "Y", "frame_start": 1}
    # inspect and the eval header name centimetres
    assert data_main(["inspect", out]) == 0
    assert "\nspace: cm, up Y, front Z\n" in capsys.readouterr().out
    r = score(ds, "test", "given", baseline_predictors(ds, "given"), surface=False, progress=False)
    assert r["raw_units"] == "cm"
    header = _table({**r, "predictions": {}}).splitlines()[1]
    assert "; raw: cm; LVE/FDD squared units" in header and "BIWI mm" not in header


def test_flags_declare_a_whole_corpus_and_none_keeps_raw_units_exactly(tmp_path):
    table, _, _, frames = _centimetre_table(str(tmp_path / "c"), {})
    out = str(tmp_path / "ds")
    m = prepare([table], out, PrepareOptions(corpus="table", recipe="none", units="cm", up="+y", front="z",
                                             progress=False)).manifest
    assert m.space == CM_SPACE
    assert m.normalisation.subjects["S1"] == {"recipe": "none", "mean": [0.0, 0.0, 0.0],
                                                    "scale": [1.0, 1.0, 1.0], "rotate_pi_about_x": False}
    ds = PreparedDataset(out)
    for seq, raw in frames.items():
        s = ds[f"S1_S_{seq}"]
        np.testing.assert_array_equal(s.vertices, raw)  # raw units, bit for bit
        np.testing.assert_array_equal(ds.to_raw("S1", s.vertices), raw.astype(np.float64))
    assert data_main(["validate", out]) == 0


def test_a_row_declaring_another_space_than_its_subject_is_skipped_in_one_line(tmp_path):
    table, *_ = _centimetre_table(str(tmp_path / "c"), {"units": "cm", "up": "+y", "front": ""},
                                  extra_row={"units": "mm"})
    m = prepare([table], str(tmp_path / "ds"), PrepareOptions(corpus="table", progress=False)).manifest
    assert m.counts.written == 3
    (skipped,) = m.skipped
    assert skipped.key == "S1_S_s9" and skipped.reason == "unreadable"
    assert skipped.message.endswith("S1 s9: units mm, up Y, but line 2 gives S1 units cm, up Y; a subject has "
                                       "one space; not read")
    assert m.space == {"units": "cm", "metres": 0.01, "up": "Y", "front": "Z"}  # front: +z where not given


def test_bad_space_cells_and_flags_are_one_line(tmp_path):
    table, *_ = _centimetre_table(str(tmp_path / "c"), {"units": "inch", "up": "+y", "front": "+z"})
    m = prepare([table], str(tmp_path / "ds"), PrepareOptions(corpus="table", progress=False)).manifest
    assert {s.message.split(": ", 1)[-1] for s in m.skipped} == {"units 'inch' is not one of m, cm, mm, "
                                                                       "unitless"}
    for kwargs, message in ((dict(up="+w"), "PrepareOptions.up: '+w' is not an axis such as +y, -z or x"),
                            (dict(up="+y", front="-y"), "PrepareOptions: up 'Y' and front '-Y' lie on one axis: "
                                                         "they must be perpendicular"),
                            (dict(units="km"), "PrepareOptions.units: unknown unit 'km'; choose one of m, cm, mm, "
                                               "unitless")):
        try:
            PrepareOptions(corpus="table", **kwargs)
        except ValueError as exc:
            assert str(exc) == message
        else:
            raise AssertionError(kwargs)


def test_biwi_keeps_pi_about_x_and_old_manifests_read_as_their_corpus():
    biwi = CorpusSpace("mm", 1e-3, "-Y", "-Z")
    assert biwi.rotation() == PI_ABOUT_X and CorpusSpace.declared("m", "y", "z").rotation() == ((0, 1), (1, 1), (2, 1))
    old = {"recipe": "codetalker", "mean": [0, 0, 0], "scale": [1, 1, 1], "rotate_pi_about_x": True}
    assert SubjectStats.from_json(old).rotation == PI_ABOUT_X
    def manifest(corpus: str, subjects: dict, **space) -> Manifest:
        template = TemplatesEntry("templates.npz", 0, "0" * 64)
        return Manifest(format="fxh-dataset", schema_version=3, tool={}, corpus=corpus, synthetic=False, fps=25,
                        source_fps=25, sample_rate=16000, samples_per_frame=640, vertices=0,
                        vertex_encoding="float32", float16_max_error=None, normalisation=Normalisation("none", {}),
                        alignment={}, templates=template, samples=(), shards=(), splits={}, default_split=None,
                        counts=Counts(0, 0, 0), skipped=(), rejected=(), ignored=(), provenance=Provenance((), {}),
                        manifest_sha256="0" * 64, **space,
                        subjects={s: SubjectEntry("", 0, 0, **sp) for s, sp in subjects.items()})

    legacy = manifest("biwi", {"F1": {}})  # a manifest made before the space was recorded
    assert dataset_space(legacy, "F1") == biwi and dataset_units(legacy) == "mm"
    mixed = manifest("table", {"A": {"space": CM_SPACE}, "B": {"space": None}}, space=None)
    assert dataset_units(mixed) == "raw units per subject: A cm, B raw units"
    assert json.dumps(dataset_units(manifest("table", {}, space=None))) == '"raw units"'
