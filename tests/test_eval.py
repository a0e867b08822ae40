"""fxh-eval: the surface metric held to brute force, to MeshLab's filter and to exact values on the
real BIWI face; the regions it reports; its per-sequence CSV; scoring any model's prediction folders
with fxh's own code, and refusing ones that do not fit; which checkpoint it scored. Every
situation is built here, on the session's tiny synthetic BIWI dataset."""

import csv
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
from kit import brute_force_distances, one_line

from fxh_data.assets import biwi_topology
from fxh_data.dataset.reader import PreparedDataset
from fxh_model.evaluation import metrics
from fxh_model.evaluation.surface import SurfaceDistance

FLIP = np.array([1.0, -1.0, -1.0])  # π about x: the synthetic corpus' raw orientation
ROUNDOFF32 = 2.0 ** -24  # float32's unit roundoff: pymeshlab returns float32 distances
# Where the real face goes: raw millimetres as the synthetic corpus puts it, the same far from the
# origin, and the unit-area normalised face as shipped
PLACEMENTS = {"raw mm": (190.0, np.array([12.0, -15.0, 9.0])),
              "raw mm, 900 mm away": (190.0, np.array([40.0, 60.0, 900.0])),
              "unit area": (1.0, np.zeros(3))}
SPLIT = ["--preset", "codetalker", "--split", "test-B"]  # one sequence, F1_79 (8 frames), F1 unseen in training
TINY = dict(encoder="tiny", lr=1e-3, freeze="all", gru_hidden=16, preset="codetalker", progress=False)


def placed_face(placement: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The real BIWI face placed (V, 3) float64, its triangles, and its radius (the largest
    distance of a vertex from the mean)."""
    topo, faces = biwi_topology()
    scale, offset = PLACEMENTS[placement]
    face = topo * FLIP * scale + offset
    return face, faces, float(np.linalg.norm(face - face.mean(0), axis=1).max())


def prediction_of(face: np.ndarray, radius: float, seed: int) -> np.ndarray:
    """A prediction off by a smooth field of ~1 % of the face (~2 mm raw) plus noise."""
    rng = np.random.default_rng(seed)
    field = sum(np.exp(-((face - c) ** 2).sum(-1) / (2 * (0.1 * radius) ** 2))[:, None]
                * rng.normal(0, 0.01 * radius, 3) for c in face[rng.choice(len(face), 8)])
    return face + field + rng.normal(0, 0.001 * radius, face.shape)


# --- the surface metric --------------------------------------------------------------------------
@pytest.mark.parametrize("placement", list(PLACEMENTS))
def test_exact_on_the_real_face_against_brute_force(placement):
    face, faces, radius = placed_face(placement)
    pred = prediction_of(face, radius, 7)
    got = SurfaceDistance(face, faces).distances(face, pred)
    rng = np.random.default_rng(1)
    sample = rng.choice(len(face), 400, replace=False)
    np.testing.assert_allclose(got[sample], brute_force_distances(pred[sample], face, faces), rtol=0,
                               atol=1e-12 * radius)
    # any points (not a mesh of the topology) take the other path and find the same distances
    np.testing.assert_allclose(SurfaceDistance(face, faces).distances(face, pred[sample]), got[sample], rtol=0,
                               atol=1e-12 * radius)


def test_agrees_with_pymeshlab_on_the_real_face_but_where_meshlab_misses_the_closest_triangle():
    pytest.importorskip("pymeshlab")
    face, faces, radius = placed_face("raw mm")
    pred = prediction_of(face, radius, 7)
    exact = SurfaceDistance(face, faces).distances(face, pred)
    reference = metrics.meshlab_surface_distances(pred, face, faces)
    # MeshLab's float32 is never nearer than the exact distance beyond its own rounding
    assert (exact - reference).max() <= 4 * ROUNDOFF32 * radius
    # the same to 1e-7 of the face's size everywhere but at a handful of vertices, where MeshLab's
    # search missed the closest triangle (an overestimate; brute force agrees with fxh there)
    apart = np.flatnonzero(np.abs(exact - reference) > 1e-7 * radius)
    assert len(apart) <= 0.001 * len(face)
    if len(apart):
        truth = brute_force_distances(pred[apart], face, faces)
        np.testing.assert_allclose(exact[apart], truth, rtol=0, atol=1e-12 * radius)
        assert np.all(reference[apart] > truth)
    assert exact.mean() == pytest.approx(reference.mean(), rel=1e-4)


@pytest.mark.parametrize("placement", list(PLACEMENTS))
def test_a_point_displaced_along_a_triangle_normal_by_d_is_at_distance_d(placement):
    face, faces, radius = placed_face(placement)
    rng = np.random.default_rng(3)
    chosen = rng.choice(len(faces), 500, replace=False)
    a, b, c = (face[faces[chosen, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    d = np.linalg.norm(b - a, axis=1) * rng.uniform(1e-4, 1e-2, len(chosen))  # small: the centroid stays closest
    points = (a + b + c) / 3 + d[:, None] * normal * rng.choice([-1.0, 1.0], (len(chosen), 1))
    np.testing.assert_allclose(SurfaceDistance(face, faces).distances(face, points), d, rtol=0, atol=1e-12 * radius)


def test_the_hierarchy_of_one_frame_measures_any_other_frame_exactly():
    """Built from one frame, refitted to a frame of another shape (another subject, scaled and
    moved): only the speed may depend on the frame it was built from."""
    face, faces, radius = placed_face("raw mm")
    other = face * np.array([1.1, 0.9, 1.3]) + 40.0 + prediction_of(face, radius, 2) - face
    pred = prediction_of(other, radius, 5)
    sample = np.random.default_rng(4).choice(len(face), 300, replace=False)
    got = SurfaceDistance(face, faces).distances(other, pred)
    np.testing.assert_array_equal(got, SurfaceDistance(other, faces).distances(other, pred))
    np.testing.assert_allclose(got[sample], brute_force_distances(pred[sample], other, faces), rtol=0,
                               atol=1e-12 * radius)


def test_one_fit_a_frame_scores_every_prediction():
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    gt = np.stack([square, square + [0, 0, 1]])  # the second frame lifted by 1
    above = gt + [0, 0, 0.25]  # every vertex 0.25 above its frame's square
    beside = gt + [2, 0, 0]  # x + 2: vertices 0, 3 one from the edge x = 1, vertices 1, 2 two
    surface = SurfaceDistance(square, faces)
    assert metrics.mean_face_vertex_errors([above, beside, gt], gt, surface) == pytest.approx([0.25, 1.5, 0.0],
                                                                                             abs=1e-15)


# --- evaluating a trained run ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def run(prepared, tmp_path_factory):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fxh_model.training.trainer import TrainOptions, train

    out = str(tmp_path_factory.mktemp("eval") / "run")
    train(prepared, out, TrainOptions(epochs=1, **TINY))
    return out


def test_regions_on_biwi_data_are_biwis(run, prepared):
    from fxh_model.checkpoint import load_run
    from fxh_model.evaluation.evaluate import evaluate

    model, _, _ = load_run(run)
    r = evaluate(model, PreparedDataset(prepared), "test-B", "codetalker", surface=False, progress=False)
    assert r["regions"] == "biwi"  # was "given": the loop variable overwrote the vertex count
    assert r["results"]["template"]["lve"] > 0


def test_csv_has_a_row_per_sequence_and_method_and_the_summary_pools_them(run, prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    path = str(tmp_path / "rows.csv")
    assert eval_main([run, prepared, "--preset", "codetalker", "--split", "test-A", "--no-surface", "--json",
                      "--csv", path]) == 0
    r = json.loads(capsys.readouterr().out)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    ds = PreparedDataset(prepared)
    keys = ds.split("test-A", "codetalker")
    assert [(x["key"], x["method"]) for x in rows] == [(k, m) for k in keys
                                                        for m in ("model", "template", "mean_offset")]
    assert list(rows[0]) == ["key", "subject", "frames", "method", "mve", "mve_raw", "lve", "lve_raw", "fdd", "fdd_raw"]
    assert all(int(x["frames"]) == ds[x["key"]].meta.frames and x["subject"] == ds[x["key"]].subject for x in rows)
    for method, res in r["results"].items():
        mine = [x for x in rows if x["method"] == method]
        frames = np.array([int(x["frames"]) for x in mine])
        for k in ("mve", "lve_raw"):  # pooled over frames
            pooled = (np.array([float(x[k]) for x in mine]) * frames).sum() / frames.sum()
            assert res[k] == pytest.approx(pooled, rel=1e-12)
        assert res["fdd"] == pytest.approx(np.mean([float(x["fdd"]) for x in mine]), rel=1e-12)  # over sequences
    assert r["normalisation"] == "faceXhubert" and r["per_sequence"] == [
        {k: (v if k in ("key", "subject", "method") else int(v) if k == "frames" else float(v)) for k, v in x.items()}
        for x in rows]
    assert eval_main([run, prepared, *SPLIT, "--no-surface", "--csv", path]) == 2  # never over a file unasked
    assert "exists" in one_line(capsys.readouterr().err)


def test_checkpoint_last_or_best_is_the_one_scored_and_said(run, prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main
    from fxh_model.checkpoint import CHECKPOINTS, read_pointer
    from fxh_model.training.trainer import TrainOptions, train

    # a run whose best checkpoint (epoch 1) is not its last (epoch 2)
    mine = str(tmp_path / "run")
    shutil.copytree(run, mine)
    first = read_pointer(mine, "best")
    keep = str(tmp_path / first["folder"])
    shutil.copytree(os.path.join(mine, CHECKPOINTS, first["folder"]), keep)
    train(prepared, mine, TrainOptions(epochs=2, resume=True, **TINY))
    shutil.copytree(keep, os.path.join(mine, CHECKPOINTS, first["folder"]))
    with open(os.path.join(mine, CHECKPOINTS, "best.json"), "w") as f:
        json.dump(first, f)
    last = read_pointer(mine, "last")
    said = {}
    for pointer, record in ((None, first), ("best", first), ("last", last)):
        argv = [mine, prepared, *SPLIT, "--no-surface", *(["--checkpoint", pointer] if pointer else [])]
        assert eval_main([*argv, "--json"]) == 0
        c = json.loads(capsys.readouterr().out)["checkpoint"]
        assert c == {"path": os.path.join(mine, CHECKPOINTS, record["folder"]), "epoch": record["epoch"],
                     "pointers": [pointer or "best"]}
        assert eval_main(argv) == 0
        said[pointer] = capsys.readouterr().out.splitlines()[0]
    folder = os.path.join(mine, CHECKPOINTS)
    assert said[None] == said["best"] == f"checkpoint {os.path.join(folder, first['folder'])} (epoch 1; best)"
    assert said["last"] == f"checkpoint {os.path.join(folder, last['folder'])} (epoch 2; last)"


# --- any model's predictions ----------------------------------------------------------------------
def write_predictions(folder, ds: PreparedDataset, keys, make) -> str:
    """``<key>.npy`` = make(sample) for each key; returns the folder."""
    os.makedirs(folder, exist_ok=True)
    for k in keys:
        np.save(os.path.join(folder, f"{k}.npy"), make(ds[k]))
    return str(folder)


def test_ground_truth_scores_zero_and_the_template_as_the_template_baseline(prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(prepared)
    keys = ds.split("test-B", "codetalker")
    truth = write_predictions(tmp_path / "truth", ds, keys, lambda s: ds.to_raw(s.subject, s.vertices, s.framestats))
    flat = write_predictions(tmp_path / "flat", ds, keys,  # the (T, V·3) layout of the trainers' vertices_npy
                             lambda s: np.repeat(s.template[None], len(s.vertices), 0).reshape(len(s.vertices), -1))
    assert eval_main(["--predictions", truth, prepared, *SPLIT, "--units", "raw", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["results"]["truth"]) == {"mve", "mve_raw", "lve", "lve_raw", "fdd", "fdd_raw", "mfve", "mfve_raw"}
    assert all(v == pytest.approx(0, abs=1e-12) for v in r["results"]["truth"].values())
    assert r["results"]["truth"]["mve_raw"] == 0 and r["surface"] == "exact"
    assert eval_main(["--predictions", flat, prepared, *SPLIT, "--units", "normalised", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["results"]["flat"] == r["results"]["template"] and r["results"]["flat"]["mfve"] > 0
    assert r["predictions"]["flat"] == {"path": flat, "units": "normalised", "ignored": [], "cropped": 0,
                                        "naming": "fxh", "condition": "none: fxh's names carry no condition",
                                        "crop": "none: each prediction has its ground truth's frame count",
                                        "conditions": {}, "unscored": []}


def test_two_folders_are_rows_of_one_table_beside_the_baselines(prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(prepared)
    keys = ds.split("test-B", "codetalker")
    ours = write_predictions(tmp_path / "ours", ds, keys, lambda s: np.asarray(s.vertices))
    theirs = write_predictions(tmp_path / "theirs", ds, keys, lambda s: np.asarray(s.vertices) * 1.01)
    assert eval_main(["--predictions", ours, theirs, prepared, *SPLIT, "--units", "normalised", "--no-surface"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"predictions: ours ({ours}, normalised units), theirs ({theirs}, normalised units)"
    assert "normalised units: faceXhubert (FaceXHuBERT's" in lines[1]
    assert lines[2].split() == ["MVE", "MVE", "raw", "LVE", "LVE", "raw", "FDD", "FDD", "raw"]
    assert [line.split()[0] for line in lines[3:7]] == ["ours", "theirs", "template", "mean_offset"]
    assert lines[7:] == ["protocol: recipe faceXhubert; predictions in normalised units; regions biwi; split "
                         "codetalker:test-B",
                         *(f"  {n}: naming fxh; condition: none: fxh's names carry no condition; crop: none: each "
                           "prediction has its ground truth's frame count" for n in ("ours", "theirs"))]
    assert float(lines[3].split()[1]) == 0 < float(lines[4].split()[1])


def test_predictions_that_do_not_fit_are_refused_in_one_line(prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(prepared)
    keys = ds.split("test-A", "codetalker")
    s = ds[keys[0]]
    args = [prepared, "--preset", "codetalker", "--split", "test-A", "--units", "normalised", "--no-surface", "--json"]

    def refused(folder, *words):
        assert eval_main(["--predictions", str(folder), *args]) == 2
        err = one_line(capsys.readouterr().err)
        assert all(w in err for w in words), err

    folder = tmp_path / "p"
    write_predictions(folder, ds, keys[1:], lambda x: np.asarray(x.vertices))
    refused(folder, f"no prediction for {keys[0]}", f"{keys[0]}.npy")
    for array, words in ((np.zeros((len(s.vertices), 5023, 3), np.float32), ("shape", "23370 vertices")),
                         (np.zeros((len(s.vertices), 100)), ("shape", "23370 vertices")),
                         (np.asarray(s.vertices)[:-1], (f"{len(s.vertices) - 1} frames", f"has {len(s.vertices)}")),
                         (np.concatenate([s.vertices, s.vertices[:2]]), (f"{len(s.vertices) + 2} frames", "--crop")),
                         (np.full(s.vertices.shape, np.nan, np.float32), ("not finite",)),
                         (np.zeros(s.vertices.shape, np.int32), ("int32",))):
        np.save(folder / f"{keys[0]}.npy", array)
        refused(folder, f"{keys[0]}.npy", *words)
    # longer predictions are cut to the ground truth with --crop, and files of no key are ignored, both said
    np.save(folder / f"{keys[0]}.npy", np.concatenate([s.vertices, s.vertices[:2]]))
    np.save(folder / "F1_01.npy", np.zeros(3))
    assert eval_main(["--predictions", str(folder), *args, "--crop"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["results"]["p"]["mve"] == 0 and r["predictions"]["p"]["cropped"] == 1
    assert r["predictions"]["p"]["ignored"] == ["F1_01"]
    # wrong use of the flags: one line, exit 2 (--units is known to be needed once the dataset is open: a
    # dataset of weights or parameters takes none)
    assert eval_main(["--predictions", str(folder), prepared]) == 2
    assert one_line(capsys.readouterr().err) == ("fxh-eval: error: --predictions of vertices takes --units "
                                                 "raw|normalised (the predictions' units)")
    for argv, words in (([str(folder), prepared, "--units", "raw"], "--predictions"),
                        (["--predictions", str(folder), prepared, "--units", "raw", "--checkpoint", "last"],
                         "--checkpoint")):
        with pytest.raises(SystemExit) as e:
            eval_main(argv)
        assert e.value.code == 2 and words in one_line(capsys.readouterr().err)


# --- every file fxh-eval opens is checked for what it is first -------------------------------------
def _eval(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(["fxh-eval", *argv], capture_output=True, text=True, timeout=timeout)  # a hang fails


@pytest.mark.parametrize("kind", ["fifo", "link to /dev/zero", "folder"])
def test_a_prediction_that_is_no_file_is_refused_in_one_line_without_opening_it(prepared, tmp_path, kind):
    ds = PreparedDataset(prepared)
    keys = ds.split("test-B", "codetalker")
    folder = tmp_path / "p"
    write_predictions(folder, ds, keys[1:], lambda s: np.asarray(s.vertices))
    bad = folder / f"{keys[0]}.npy"
    {"fifo": os.mkfifo, "link to /dev/zero": lambda p: os.symlink("/dev/zero", p), "folder": os.mkdir}[kind](bad)
    r = _eval("--predictions", str(folder), prepared, *SPLIT, "--units", "normalised", "--no-surface")
    assert r.returncode == 2
    what = {"fifo": "fifo", "link to /dev/zero": "character device", "folder": "folder"}[kind]
    assert one_line(r.stderr) == f"fxh-eval: error: {bad}: {what}, not read; a prediction is a .npy file"


def test_a_fifo_among_files_of_no_key_is_listed_not_opened_and_the_rest_scored(prepared, tmp_path):
    ds = PreparedDataset(prepared)
    keys = ds.split("test-B", "codetalker")
    folder = write_predictions(tmp_path / "p", ds, keys, lambda s: np.asarray(s.vertices))
    os.mkfifo(os.path.join(folder, "F1_01.npy"))
    r = _eval("--predictions", folder, prepared, *SPLIT, "--units", "normalised", "--no-surface", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["results"]["p"]["mve"] == 0
    assert "ignored 1 .npy files that are no key of codetalker:test-B: F1_01" in r.stderr


@pytest.mark.parametrize("name", ["manifest.json", "templates.npz", "the scored sample's shard"])
def test_a_dataset_file_replaced_by_a_fifo_is_refused_in_one_line(prepared_copy, tmp_path, name):
    ds = PreparedDataset(prepared_copy)
    keys = ds.split("test-B", "codetalker")
    folder = write_predictions(tmp_path / "p", ds, keys, lambda s: np.asarray(s.vertices))
    shard = ds.record(keys[0]).shard
    path = os.path.join(prepared_copy, shard if name.startswith("the") else name)
    os.remove(path)
    os.mkfifo(path)
    r = _eval("--predictions", folder, prepared_copy, *SPLIT, "--units", "normalised", "--no-surface")
    assert r.returncode == 2
    assert one_line(r.stderr).startswith(f"fxh-eval: error: {path}: fifo, not read")


# --- --csv: checked before anything is evaluated; its missing folders are made --------------------------
def test_csv_under_a_file_is_refused_before_evaluating_and_missing_folders_are_made(prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(prepared)
    keys = ds.split("test-B", "codetalker")
    (tmp_path / "plain").write_text("theirs")
    empty = tmp_path / "empty"
    empty.mkdir()  # no prediction at all: evaluating would refuse it, the --csv check comes first
    csv_path = tmp_path / "plain" / "x.csv"
    args = [prepared, *SPLIT, "--units", "normalised", "--no-surface", "--csv"]
    assert eval_main(["--predictions", str(empty), *args, str(csv_path)]) == 2
    assert one_line(capsys.readouterr().err) == (f"fxh-eval: error: {csv_path}: {tmp_path / 'plain'} is a file, not a "
                                                 "folder; choose another --csv")
    folder = write_predictions(tmp_path / "p", ds, keys, lambda s: np.asarray(s.vertices))
    made = tmp_path / "new" / "sub" / "x.csv"
    assert eval_main(["--predictions", folder, *args, str(made)]) == 0
    with open(made) as f:
        assert [r["method"] for r in csv.DictReader(f)] == ["p", "template", "mean_offset"]
