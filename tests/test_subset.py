"""Vertex subsets and region lists for any topology (issue 19, item 3): a whole-head mesh whose
face is kept with ``--vertices`` and scored on lip and upper-face lists given with ``--regions``."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
from kit import noise_audio, ply_ascii, wav_bytes

from fxh_cli.data import main as data_main
from fxh_cli.evaluate import main as eval_main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import InputError
from fxh_data.prepare.pipeline import PrepareOptions, prepare
from fxh_data.prepare.subset import read_index_file, read_selection

V, T = 40, 8  # the whole head's vertices; frames per sequence
# The face: vertices 0–19 and 30–35 (20–29 and 36–39 are eyes, teeth, neck); the file lists them
# out of order, fxh keeps them in mesh order.
FACE = [*range(30, 36), *range(20)]
KEEP = np.array(sorted(FACE))
# Faces of the head: a strip (i, i+1, i+2); those with all three vertices kept, re-indexed
# (30–35 become 20–25).
HEAD_FACES = np.array([[i, i + 1, i + 2] for i in range(V - 2)])
KEPT_FACES = [[i, i + 1, i + 2] for i in range(18)] + [[20 + j, 21 + j, 22 + j] for j in range(4)]
LIPS, UPPER = [2, 5, 31, 33], [10, 12, 14, 34]  # in the head's (full) indexing
LIPS_KEPT, UPPER_KEPT = [2, 5, 21, 23], [10, 12, 14, 24]  # the same vertices in the subset


def _head(seed: int = 0) -> np.ndarray:
    """A whole head in cm: a small face, and eyes/teeth/neck that span far more."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 3, (V, 3))
    v[20:30] *= 10
    v[36:] *= 10
    return v.astype(np.float32).astype(np.float64)  # what a PLY of float32 coordinates holds


def _frames(template: np.ndarray, seed: int) -> np.ndarray:
    return (template[None] + np.random.default_rng(seed).normal(0, 0.2, (T, V, 3))).astype(np.float32)


def _corpus(root) -> dict[str, np.ndarray]:
    """A mesh-sequence corpus of the head: subject S1, sequences 01 (train) and 39 (test)."""
    template = _head()
    os.makedirs(root / "templates")
    os.makedirs(root / "audio")
    (root / "templates" / "S1.ply").write_bytes(ply_ascii(template, HEAD_FACES))
    frames = {}
    for i, seq in enumerate(["01", "39"]):
        frames[seq] = _frames(template, seed=10 + i)
        os.makedirs(root / "S1" / seq)
        for t, frame in enumerate(frames[seq]):
            (root / "S1" / seq / f"mesh{t + 1}.ply").write_bytes(ply_ascii(frame, HEAD_FACES))
        (root / "audio" / f"S1_{seq}.wav").write_bytes(wav_bytes(noise_audio(T / 25, 16000, seed=i), 16000))
    frames["template"] = template
    return frames


def _regions(folder, lips=LIPS, upper=UPPER):
    os.makedirs(folder, exist_ok=True)
    (folder / "lve.txt").write_text(", ".join(map(str, lips)))  # CodeTalker's format
    (folder / "fdd.txt").write_text(", ".join(map(str, upper)))
    return str(folder)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """The corpus, prepared with the face subset (a JSON index list) and full-indexed regions."""
    root = tmp_path_factory.mktemp("head")
    frames = _corpus(root / "corpus")
    (root / "face.json").write_text(json.dumps(FACE))
    regions = _regions(root / "regions")
    out = str(root / "ds")
    assert data_main(["prepare", str(root / "corpus"), "-o", out, "--from", "meshseq", "--vertices",
                      str(root / "face.json"), "--regions", regions, "--quiet"]) == 0
    return root, out, frames


def test_the_subset_is_kept_in_mesh_order_with_faces_reindexed_and_recorded(head):
    root, out, frames = head
    ds = PreparedDataset(out)
    m = ds.manifest.to_json()
    assert m["vertices"] == 26
    assert m["representation"] == {"kind": "vertices", "topology": "unnamed", "vertices": 26}  # the kept ones
    np.testing.assert_array_equal(ds.template("S1", raw=True), frames["template"][KEEP])
    np.testing.assert_array_equal(ds.faces, KEPT_FACES)
    sha = hashlib.sha256((root / "face.json").read_bytes()).hexdigest()
    assert m["vertex_subset"] == {"file": str(root / "face.json"), "sha256": sha, "form": "indices",
                                  "mesh_vertices": 40, "kept": 26, "mesh_faces": 38, "kept_faces": 22,
                                  "order": "mesh"}
    lve, fdd = (hashlib.sha256((root / "regions" / f"{n}.txt").read_bytes()).hexdigest() for n in ("lve", "fdd"))
    assert m["regions"] == {"folder": str(root / "regions"), "indexing": "full",
                            "lve": {"file": str(root / "regions" / "lve.txt"), "sha256": lve, "vertices": 4,
                                    "array": "regions.lve"},
                            "fdd": {"file": str(root / "regions" / "fdd.txt"), "sha256": fdd, "vertices": 4,
                                    "array": "regions.fdd"}}
    lips, upper = ds.regions
    assert lips.tolist() == LIPS_KEPT and upper.tolist() == UPPER_KEPT
    assert data_main(["validate", out]) == 0


def test_statistics_are_those_of_the_kept_vertices(head):
    _, out, frames = head
    ds = PreparedDataset(out)
    face = frames["template"][KEEP]  # faceXhubert: the mean and the per-axis range of the kept face
    st = ds.stats("S1")
    np.testing.assert_array_equal(st.mean, face.mean(0))
    np.testing.assert_array_equal(st.scale, face.max(0) - face.min(0))
    assert not np.allclose(st.scale, np.ptp(frames["template"], 0))  # the head's range is far larger
    s = ds["S1_39"]
    expected = (frames["39"][:, KEEP].astype(np.float64) - face.mean(0)) / (face.max(0) - face.min(0))
    np.testing.assert_allclose(s.vertices, expected, rtol=0, atol=1e-6)


def test_eval_scores_lve_and_fdd_on_the_recorded_regions(head, capsys):
    root, out, frames = head
    pred_dir = root / "pred"
    os.makedirs(pred_dir, exist_ok=True)
    pred = frames["39"][:, KEEP] + np.random.default_rng(5).normal(0, 0.5, (T, 26, 3)).astype(np.float32)
    np.save(pred_dir / "S1_39.npy", pred)
    assert eval_main(["--predictions", str(pred_dir), out, "--units", "raw", "--split", "test", "--no-surface",
                      "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    r = json.loads(captured.out)
    assert "need lip and upper-face" not in captured.err
    # independent numpy: per frame the max over lip vertices of the squared error, mean over frames
    gt = frames["39"][:, KEEP].astype(np.float64)
    sq = ((pred.astype(np.float64) - gt) ** 2).sum(-1)
    lve_raw = sq[:, LIPS_KEPT].max(1).mean()
    tmpl = frames["template"][KEEP]

    def motion(x):
        return (((x - tmpl) ** 2).sum(-1)[:, UPPER_KEPT]).std(0).mean()
    fdd_raw = motion(gt) - motion(pred.astype(np.float64))
    res = r["results"]["pred"]
    assert res["lve_raw"] == pytest.approx(lve_raw, rel=1e-6)
    assert res["fdd_raw"] == pytest.approx(fdd_raw, rel=1e-5, abs=1e-9)
    assert r["regions"] == "dataset"
    assert r["region_lists"]["lve_vertices"] == 4 and r["region_lists"]["fdd_vertices"] == 4
    assert r["region_lists"]["recorded"]["folder"] == str(root / "regions")
    assert eval_main(["--predictions", str(pred_dir), out, "--units", "raw", "--split", "test", "--no-surface",
                      "--quiet"]) == 0
    header = capsys.readouterr().out.splitlines()[1]
    assert f"; regions: the dataset's (lve 4, fdd 4 vertices; from {root / 'regions'}, full indexing, lve sha256 " \
           in header


def test_a_topology_without_lists_says_in_one_line_that_lve_fdd_need_regions(tmp_path, capsys):
    _corpus(tmp_path / "corpus")
    out = str(tmp_path / "ds")
    prepare(str(tmp_path / "corpus"), out, PrepareOptions(corpus="meshseq", progress=False))
    ds = PreparedDataset(out)
    np.save(tmp_path / "S1_39.npy", np.asarray(ds["S1_39"].vertices))
    os.makedirs(tmp_path / "p")
    os.replace(tmp_path / "S1_39.npy", tmp_path / "p" / "S1_39.npy")
    assert eval_main(["--predictions", str(tmp_path / "p"), out, "--units", "normalised", "--split", "test",
                      "--no-surface", "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        "fxh-eval: note: LVE and FDD need lip and upper-face vertex lists, which this topology (40 vertices) has "
        "none of: give them with --regions DIR (lve.txt, fdd.txt) here, or to fxh-data prepare to record them in "
        "the dataset"]
    r = json.loads(captured.out)
    assert r["regions"] is None and r["region_lists"] is None
    assert set(r["results"]["p"]) == {"mve", "mve_raw"}  # the other metrics still given
    assert r["results"]["p"]["mve"] == 0.0


def test_subset_indexing_and_a_txt_mask_give_the_same_dataset(head, tmp_path):
    root, out, _ = head
    mask = np.zeros(V, int)
    mask[KEEP] = 1
    (tmp_path / "face.txt").write_text("\n".join(map(str, mask)))
    regions = _regions(tmp_path / "regions", LIPS_KEPT, UPPER_KEPT)
    other = str(tmp_path / "ds")
    prepare(str(root / "corpus"), other, PrepareOptions(corpus="meshseq", progress=False,
                                                       vertices=str(tmp_path / "face.txt"), regions=regions,
                                                       regions_indexing="subset"))
    a, b = PreparedDataset(out), PreparedDataset(other)
    assert b.manifest.vertex_subset.form == "mask"
    assert b.manifest.regions.indexing == "subset"
    for key in a.keys():
        np.testing.assert_array_equal(a[key].vertices, b[key].vertices)
    np.testing.assert_array_equal(a.regions[0], b.regions[0])
    np.testing.assert_array_equal(a.regions[1], b.regions[1])
    for x, y in zip((a.manifest, b.manifest), ("shards", "shards"), strict=True):
        assert getattr(x, y)


@pytest.mark.parametrize("name, text, message", [
    ("a.json", "[3, 1, 3]", "vertex index 3 is listed twice"),
    ("a.json", "[]", "no vertex index in it"),
    ("a.json", "[1, -2]", "negative vertex index -2"),
    ("a.json", "[1, 2.5]", "2.5 is no vertex index; expected a JSON list of vertex indices or of true/false (a mask)"),
    ("a.json", "[[1]]", "nested JSON; expected a JSON list of vertex indices or of true/false (a mask)"),
    ("a.json", "{\"a\": 1}", "a JSON dict; expected a JSON list of vertex indices or of true/false (a mask)"),
    ("a.json", "[false, false]", "a mask of 2 vertices that keeps none"),
    ("a.txt", "1, 2, x", "'x' is no vertex index; expected 0-based vertex indices separated by commas or spaces, "
                         "or a mask of 0s and 1s"),
    ("a.txt", "", "no vertex index in it"),
    ("a.txt", "1 ２", "not ASCII text; expected 0-based vertex indices separated by commas or spaces"),
    ("a.txt", "0 0 0", "a mask of 3 vertices that keeps none"),
    ("a.txt", "1" * 30, "vertex index 111111111111111111111111… is beyond any mesh"),
])
def test_a_bad_index_file_is_one_line_naming_it(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError) as e:
        read_index_file(str(path))
    assert str(e.value) == f"{path}: {message}"


def test_index_forms(tmp_path):
    for name, text, form, values in [("a.json", "[5, 0, 2]", "indices", [0, 2, 5]),
                                     ("b.json", "[true, false, true]", "mask", [True, False, True]),
                                     ("c.txt", "5, 0,\n2", "indices", [0, 2, 5]),
                                     ("d.txt", "0 1", "indices", [0, 1]),  # no value repeats: an index list
                                     ("e.txt", "1 0 1", "mask", [True, False, True])]:
        (tmp_path / name).write_text(text)
        f = read_index_file(str(tmp_path / name))
        assert (f.form, f.values.tolist()) == (form, values), name


def test_a_subset_or_region_that_does_not_fit_the_mesh_skips_its_subject_in_one_line(tmp_path):
    _corpus(tmp_path / "corpus")
    (tmp_path / "far.json").write_text("[0, 1, 40]")
    r = prepare(str(tmp_path / "corpus"), str(tmp_path / "ds"),
                PrepareOptions(corpus="meshseq", progress=False, vertices=str(tmp_path / "far.json")))
    template = os.path.join("corpus", "templates", "S1.ply")  # as sources are named: from the folder given
    m = r.manifest
    assert m.counts.to_json() == {"input_sequences": 2, "written": 0, "skipped": 2}
    assert {s.message for s in m.skipped} == {
        f"{tmp_path / 'far.json'}: vertex index 40 is beyond the 40 vertices (0 to 39) of template S1 ({template})"}
    assert not os.path.exists(tmp_path / "ds" / "manifest.json")
    (tmp_path / "mask.txt").write_text("1 1 0")
    m = prepare(str(tmp_path / "corpus"), str(tmp_path / "ds2"),
                PrepareOptions(corpus="meshseq", progress=False, vertices=str(tmp_path / "mask.txt"))).manifest
    assert m.skipped[0].message == (f"{tmp_path / 'mask.txt'}: a mask of 3 vertices, but template S1 "
                                          f"({template}) has 40")
    (tmp_path / "face.json").write_text(json.dumps(FACE))
    regions = _regions(tmp_path / "regions", [2, 25], UPPER)  # vertex 25 is an eye's, not the face's
    m = prepare(str(tmp_path / "corpus"), str(tmp_path / "ds3"),
                PrepareOptions(corpus="meshseq", progress=False, vertices=str(tmp_path / "face.json"),
                               regions=regions)).manifest
    assert m.skipped[0].message == (
        f"{tmp_path / 'regions' / 'lve.txt'}: 1 of its 2 vertices are not in the --vertices subset "
        f"{tmp_path / 'face.json'} (first: 25); give a subset that holds them, or lists in subset indexing "
        "(--regions-indexing subset)")
    assert m.skipped[0].reason == "regions"


def test_another_subset_on_a_finished_dataset_is_refused_the_same_one_up_to_date(head, tmp_path):
    from fxh_data.errors import DatasetError

    root, out, _ = head
    same = PrepareOptions(corpus="meshseq", progress=False, vertices=str(root / "face.json"),
                          regions=str(root / "regions"))
    assert prepare(str(root / "corpus"), out, same).up_to_date
    (tmp_path / "face.json").write_text(json.dumps(FACE[:-1]))
    with pytest.raises(DatasetError, match=r"\(other --vertices/--regions files or contents \(or none\)\)"):
        prepare(str(root / "corpus"), out, PrepareOptions(corpus="meshseq", progress=False,
                                                          vertices=str(tmp_path / "face.json")))


@pytest.mark.parametrize("recipe", ["isotropic", "codetalker"])
def test_other_recipes_compute_their_statistics_on_the_kept_vertices(head, tmp_path, recipe):
    from fxh_data.prepare.normalize import subject_stats

    root, _, frames = head
    out = str(tmp_path / "ds")
    prepare(str(root / "corpus"), out, PrepareOptions(corpus="meshseq", progress=False, recipe=recipe,
                                                      vertices=str(root / "face.json")))
    ds = PreparedDataset(out)
    expected = subject_stats(frames["template"][KEEP], np.array(KEPT_FACES), recipe, "face")
    np.testing.assert_array_equal(ds.stats("S1").scale, expected.scale)
    np.testing.assert_array_equal(ds.stats("S1").mean, expected.mean)
    if recipe == "isotropic":  # by hand: the kept face's largest axis range
        assert ds.stats("S1").scale.tolist() == [np.ptp(frames["template"][KEEP], 0).max()] * 3
    assert data_main(["validate", out]) == 0


def test_a_regions_folder_without_both_lists_is_refused_before_anything_is_read(tmp_path):
    os.makedirs(tmp_path / "regions")
    (tmp_path / "regions" / "lve.txt").write_text("1, 2")
    with pytest.raises(InputError) as e:
        read_selection(None, str(tmp_path / "regions"))
    assert str(e.value) == (f"{tmp_path / 'regions' / 'fdd.txt'}: missing: --regions needs lve.txt and fdd.txt "
                            "(lip and upper-face vertex indices)")
    os.mkfifo(tmp_path / "fifo.txt")
    with pytest.raises(InputError) as e:
        read_selection(str(tmp_path / "fifo.txt"), None)
    assert str(e.value).startswith(f"{tmp_path / 'fifo.txt'}: ")
