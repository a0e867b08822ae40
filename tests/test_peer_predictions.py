"""fxh-eval --predictions on peers' outputs as they save them (docs/facts.md §10): FaceFormer's and
CodeTalker's ``<wav stem>_condition_<subject>.npy``, FaceXHuBERT's main.py and predict.py names,
several conditions per sample, squeezed and unsqueezed arrays, longer predictions cut as
CodeTalker's ``main/cal_metric.py`` cuts them, on a dataset holding a protocol's test sequences
only. Predictions are the ground truth plus known offsets; LVE and FDD are recomputed here with
numpy as cal_metric.py computes them."""

import json
import os

import numpy as np
import pytest
from kit import one_line

from fxh_data.assets import biwi_region
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.prepare.pipeline import PrepareOptions, prepare
from fxh_data.prepare.synth import SynthOptions, synth

# Test-A's F2 (a training subject) and Test-B's F1 (unseen), sentences e37 and e39 only: no
# training sequence of either preset
TEST_ONLY = SynthOptions(subjects=("F1", "F2"), sentences=(77, 79), seconds=0.3)
STEMS = {"F1_77": "F1_e37", "F1_79": "F1_e39", "F2_77": "F2_e37", "F2_79": "F2_e39"}  # BIWI's wav stems
CONDITIONS = ("F2", "F3", "M3")  # training subjects a Test-B sample is conditioned on
NORMALISED = ["--units", "normalised", "--no-surface", "--preset", "codetalker", "--json"]
OWN_RULE = "the sample's own subject, else its only one (CodeTalker main/cal_metric.py, Test-A)"
CROP_RULE = "predictions longer than the ground truth cut to its length (CodeTalker main/cal_metric.py)"
NO_MEAN_OFFSET = ("fxh-eval: note: no mean_offset baseline: the codetalker:train split holds no sequence in this "
                  "dataset, so there is no training set to take a mean offset from")


@pytest.fixture(scope="module")
def test_only(tmp_path_factory) -> str:
    corpus = str(tmp_path_factory.mktemp("corpus"))
    synth(corpus, TEST_ONLY, progress=False)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    prepare(sorted(os.path.join(corpus, n) for n in os.listdir(corpus) if n.endswith(".tgz")), out,
            PrepareOptions(progress=False))
    return out


def offset(seed: int, n_vertices: int) -> np.ndarray:
    """A known (V, 3) offset field, ~1 % of the normalised face."""
    return np.random.default_rng(seed).normal(0, 0.01, (n_vertices, 3)).astype(np.float32)


def motion_std(x: np.ndarray, template: np.ndarray, upper: np.ndarray) -> float:
    """cal_metric.py's upper-face motion: per vertex the std over time of ‖x_t − template‖², mean."""
    return float(np.std(((x[:, upper] - template[upper]) ** 2).sum(-1), axis=0).mean())


def by_hand(preds: dict[str, list[np.ndarray]], ds: PreparedDataset) -> dict[str, float]:
    """MVE and LVE pooled over frames, FDD over sequences; a sequence of several predictions
    (conditions) takes the mean of their values. Predictions cut to the ground truth."""
    lips, upper = biwi_region("lve"), biwi_region("fdd")
    frames, mve, lve, fdd = [], [], [], []
    for key, options in preds.items():
        s = ds[key]
        gt = np.asarray(s.vertices, np.float64)
        ps = [np.asarray(p, np.float64).reshape(-1, gt.shape[1], 3)[:len(gt)] for p in options]
        frames.append(len(gt))
        mve.append(np.mean([np.linalg.norm(p - gt, axis=-1).mean() for p in ps]))
        lve.append(np.mean([((p - gt)[:, lips] ** 2).sum(-1).max(1).mean() for p in ps]))
        fdd.append(np.mean([motion_std(gt, s.template, upper) - motion_std(p, s.template, upper) for p in ps]))
    w = np.array(frames, np.float64)
    return {"mve": float((np.array(mve) * w).sum() / w.sum()), "lve": float((np.array(lve) * w).sum() / w.sum()),
            "fdd": float(np.mean(fdd))}


def assert_scores(got: dict, expected: dict) -> None:
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, rel=1e-5, abs=1e-12), k


def test_faceformer_names_on_a_test_only_dataset_are_scored_as_cal_metric_scores_test_a(test_only, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(test_only)
    keys = ds.split("test-A", "codetalker")
    assert keys == ["F2_77", "F2_79"] and ds.split("train", "codetalker") == []
    folder, scored = tmp_path / "ff", {}
    folder.mkdir()
    n_vertices = ds.manifest.vertices
    for i, key in enumerate(keys):
        gt = np.asarray(ds[key].vertices)
        own = np.concatenate([gt + offset(i, n_vertices), gt[:3]])  # 3 frames more than the ground truth
        flat = own.reshape(len(own), -1)
        # the trainers' squeezed (T, 3V) output, and once unsqueezed (1, T, 3V)
        np.save(folder / f"{STEMS[key]}_condition_F2.npy", flat if i == 0 else flat[None])
        np.save(folder / f"{STEMS[key]}_condition_F3.npy", gt + offset(10 + i, n_vertices))  # not its subject
        scored[key] = [own]
    np.save(folder / "F1_e37_condition_F2.npy", np.zeros(3))  # no sample of the split
    assert eval_main(["--predictions", str(folder), test_only, *NORMALISED, "--split", "test-A"]) == 0
    out, err = capsys.readouterr()
    r = json.loads(out)
    assert_scores(r["results"]["ff"], by_hand(scored, ds))
    assert r["results"]["ff"]["lve"] == pytest.approx(  # uniform in time: the largest lip offset, squared
        np.mean([(offset(i, n_vertices)[biwi_region("lve")].astype(np.float64) ** 2).sum(-1).max()
                 for i in range(2)]), rel=1e-4)
    assert list(r["results"]) == ["ff", "template"] and r["left_out"] == {"mean_offset": NO_MEAN_OFFSET.split(": ")[-1]}
    assert r["predictions"]["ff"] == {
        "path": str(folder), "units": "normalised", "ignored": ["F1_e37_condition_F2"], "cropped": 2,
        "naming": "faceformer", "condition": OWN_RULE, "crop": CROP_RULE,
        "conditions": {"F2_77": ["F2"], "F2_79": ["F2"]},
        "unscored": ["F2_e37_condition_F3.npy", "F2_e39_condition_F3.npy"]}
    assert r["protocol"] == {"recipe": "faceXhubert", "units": "normalised", "regions": "biwi",
                             "split": "codetalker:test-A", "naming": {"ff": "faceformer"},
                             "condition": {"ff": OWN_RULE}, "crop": {"ff": CROP_RULE}}
    assert NO_MEAN_OFFSET in err.splitlines()
    assert ("fxh-eval: note: ff: 2 predictions cut to their ground truth's length (as the faceformer protocol does)"
            in err.splitlines())
    # --naming codetalker reads the same names; the table ends with the protocol
    assert eval_main(["--predictions", str(folder), test_only, *NORMALISED[:-1], "--split", "test-A",
                      "--naming", "codetalker"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines[3:5]] == ["ff", "template"]
    assert lines[5:] == ["protocol: recipe faceXhubert; predictions in normalised units; regions biwi; "
                         "split codetalker:test-A",
                         f"  ff: naming codetalker; condition: {OWN_RULE}; crop: {CROP_RULE}"]


@pytest.mark.parametrize("form", ["main.py", "predict.py"])
def test_faceXhubert_names_with_several_conditions_of_an_unseen_subject(test_only, tmp_path, capsys, form):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(test_only)
    keys = ds.split("test-B", "codetalker")
    assert keys == ["F1_77", "F1_79"]
    folder, preds = tmp_path / "fxh", {}
    folder.mkdir()
    n_vertices = ds.manifest.vertices
    for i, key in enumerate(keys):
        gt = np.asarray(ds[key].vertices)
        for j, c in enumerate(CONDITIONS):
            pred = gt + offset(20 + 3 * i + j, n_vertices)
            name = (f"{key}_condition_{c}" if form == "main.py"  # FaceXHuBERT's key: e37 → 77
                    else f"{STEMS[key]}_emotional_F1_Condition_{c}")
            np.save(folder / f"{name}.npy", pred.reshape(len(gt), -1))
            preds.setdefault(key, []).append(pred)
    if form == "predict.py":  # predict.py's output for another subject's face: not F1's prediction
        np.save(folder / "F1_e37_emotional_M1_Condition_F2.npy", np.zeros(3))
    args = ["--predictions", str(folder), test_only, *NORMALISED, "--split", "test-B"]
    # CodeTalker's rule wants the sample's own subject: F1 has none, so say what to choose
    assert eval_main(args) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-eval: error: {folder}: F1_77 has predictions conditioned on F2, F3, M3, none on its own subject F1: "
        "choose one with --condition, or --condition all to average them")
    # one condition, as asked
    assert eval_main([*args, "--condition", "F3"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert_scores(r["results"]["fxh"], by_hand({k: [p[1]] for k, p in preds.items()}, ds))
    assert r["predictions"]["fxh"]["naming"] == "faceXhubert"
    assert r["predictions"]["fxh"]["conditions"] == {"F1_77": ["F3"], "F1_79": ["F3"]}
    assert r["protocol"]["condition"] == {"fxh": "F3 for every sample (--condition F3)"}
    assert len(r["predictions"]["fxh"]["unscored"]) == 4
    # every condition: each scored, the sequence's metrics averaged over them
    assert eval_main([*args, "--condition", "all"]) == 0
    r = json.loads(capsys.readouterr().out)
    expected = by_hand(preds, ds)
    assert_scores(r["results"]["fxh"], expected)
    assert r["results"]["fxh"]["lve"] != pytest.approx(by_hand({k: [p[0]] for k, p in preds.items()}, ds)["lve"])
    assert r["predictions"]["fxh"]["conditions"] == {k: list(CONDITIONS) for k in keys}
    assert r["protocol"]["condition"] == {"fxh": "every condition in the folder scored, each sequence's metrics "
                                                 "averaged over them (--condition all)"}
    assert r["predictions"]["fxh"]["ignored"] == (["F1_e37_emotional_M1_Condition_F2"] if form == "predict.py" else [])
    # a condition no file has
    assert eval_main([*args, "--condition", "M5"]) == 2
    assert one_line(capsys.readouterr().err) == (f"fxh-eval: error: {folder}: no prediction of F1_77 conditioned on "
                                                 "M5; it has F2, F3, M3")


def test_names_of_another_naming_or_of_two_are_refused_in_one_line(test_only, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    ds = PreparedDataset(test_only)
    folder = tmp_path / "p"
    folder.mkdir()
    for key in ("F2_77", "F2_79"):
        np.save(folder / f"{STEMS[key]}_condition_F2.npy", np.asarray(ds[key].vertices))
    args = [test_only, *NORMALISED, "--split", "test-A"]
    # fxh's own names asked for: the missing file is named as fxh names it
    assert eval_main(["--predictions", str(folder), *args, "--naming", "fxh"]) == 2
    assert one_line(capsys.readouterr().err) == (f"fxh-eval: error: {folder}: no prediction for F2_77 "
                                                 f"({folder / 'F2_77.npy'}) nor for 1 more of the split's 2 keys")
    assert eval_main(["--predictions", str(folder), *args, "--naming", "faceXhubert"]) == 2
    assert one_line(capsys.readouterr().err) == (f"fxh-eval: error: {folder}: no prediction for F2_77 "
                                                 f"({folder / 'F2_77_condition_F2.npy'}, as faceXhubert names it) "
                                                 "nor for 1 more of the split's 2 keys")
    # one sample in FaceXHuBERT's main.py names beside FaceFormer's: a mix, not guessed
    np.save(folder / "F2_79_condition_F3.npy", np.asarray(ds["F2_79"].vertices))
    assert eval_main(["--predictions", str(folder), *args]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-eval: error: {folder}: mixes faceformer names (F2_e37_condition_F2.npy) and faceXhubert names "
        "(F2_79_condition_F3.npy); give --naming, or keep one model's files in a folder")
    os.remove(folder / "F2_79_condition_F3.npy")
    # two files of one sample and condition (predict.py's two wav stems)
    np.save(folder / "F2_e37_cut_emotional_F2_Condition_F2.npy", np.asarray(ds["F2_77"].vertices))
    np.save(folder / "F2_77_emotional_F2_Condition_F2.npy", np.asarray(ds["F2_77"].vertices))
    assert eval_main(["--predictions", str(folder), *args, "--naming", "faceXhubert"]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-eval: error: {folder}: F2_77_emotional_F2_Condition_F2.npy and F2_e37_cut_emotional_F2_Condition_F2.npy "
        "are both F2_77 conditioned on F2; keep one")
    # a folder of no naming, and --naming/--condition without --predictions
    empty = tmp_path / "empty"
    empty.mkdir()
    assert eval_main(["--predictions", str(empty), *args]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-eval: error: {empty}: no .npy file is named after a sample of the split as fxh names them (F2_77.npy), "
        "nor as FaceFormer/CodeTalker (F2_e37_condition_F2.npy) or FaceXHuBERT (F2_77_condition_F2.npy) do")
    with pytest.raises(SystemExit) as e:
        eval_main(["run", test_only, "--condition", "all"])
    assert e.value.code == 2 and "--condition" in one_line(capsys.readouterr().err)
