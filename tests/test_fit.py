"""Weight fits (fxh_data.motion.fit): exact recovery of weights a synthetic rig generated (bounds
included), the residual as the RMS of (fitted decode − input) computed here, and the optimum
against scipy's bounded least squares on the same objective written out in full."""

import json
import os

import numpy as np
import pytest
import soundfile as sf
from kit import cli, flame_model_file, noise_audio, obj_bytes, one_line, small_face, weights_table
from scipy.optimize import lsq_linear

from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import InputError, UsageError
from fxh_data.motion.fit import fit_weights
from fxh_data.motion.rig import load_rig
from fxh_data.prepare.pipeline import PrepareOptions, prepare


def synthetic_rig(tmp_path, c=12, v=400, seed=0, correlated=True):
    """A synthetic Audio2Face-3D-style .npz rig (metres): a random neutral, deltas of a few mm that
    overlap (each a mix of the others plus its own part, as real blendshapes share regions)."""
    rng = np.random.default_rng(seed)
    neutral = rng.normal(0, 0.05, (v, 3)).astype(np.float32)
    base = rng.normal(0, 0.003, (c, v, 3))
    deltas = (base + 0.6 * np.einsum("cd,dvk->cvk", rng.uniform(0, 1, (c, c)) / c, base)) if correlated else base
    names = [f"shape{i:02d}" for i in range(c)]
    path = str(tmp_path / "bs_skin.npz")
    np.savez(path, poseNames=["neutral", *names], neutral=neutral, rig_version="1.0",
             **{n: d.astype(np.float32) for n, d in zip(names, deltas, strict=True)})
    return load_rig(path)


def generated_weights(t, c, seed=1):
    """(T, C) weights in [0, 1] with about a fifth exactly 0 and a fifth exactly 1."""
    return np.random.default_rng(seed).uniform(-0.3, 1.3, (t, c)).clip(0, 1).astype(np.float32)


def decode64(rig, weights):
    """neutral + Σ w·delta in float64, computed here."""
    return rig.neutral.astype(np.float64) + np.einsum("tc,cvk->tvk", np.asarray(weights, np.float64),
                                                      rig.deltas.astype(np.float64))


def rms(error):
    return np.sqrt((error ** 2).sum(axis=2).mean(axis=1))


@pytest.mark.parametrize("correlated", [False, True])
def test_noise_free_weights_recovered_exactly(tmp_path, correlated):
    rig = synthetic_rig(tmp_path, c=52, v=600, correlated=correlated)
    w = generated_weights(300, 52)
    assert (w == 0).mean() > 0.1 and (w == 1).mean() > 0.1
    fit = fit_weights(rig, decode64(rig, w).astype(np.float32))
    assert fit.weights.dtype == np.float32 and fit.weights.shape == (300, 52)
    np.testing.assert_allclose(fit.weights, w, rtol=0, atol=1e-5)
    assert fit.weights.min() >= 0 and fit.weights.max() <= 1
    assert fit.residual.max() < 1e-7  # float32 vertices: ~1e-8 m of rounding


def test_noisy_residual_is_the_rms_of_the_fitted_decode(tmp_path):
    rig = synthetic_rig(tmp_path)
    w = generated_weights(40, 12)
    frames = (decode64(rig, w) + np.random.default_rng(2).normal(0, 0.001, (40, 400, 3))).astype(np.float32)
    fit = fit_weights(rig, frames)
    expected = rms(decode64(rig, fit.weights) - frames.astype(np.float64))
    np.testing.assert_allclose(fit.residual, expected, rtol=1e-9)
    assert fit.residual.dtype == np.float64 and 0.0015 < fit.residual.mean() < 0.002  # √3 · 1 mm, less the fit


def _stacked(rig, frames, l2, smooth):
    """The whole objective (fit.py's docstring) as one linear least-squares system in T·C unknowns."""
    t, c = len(frames), len(rig.names)
    d = rig.deltas.reshape(c, -1).astype(np.float64)
    scale = (d * d).sum() / c
    rows = [np.kron(np.eye(t), d.T / np.sqrt(scale))]
    rhs = [((frames.reshape(t, -1) - rig.neutral.reshape(-1)) / np.sqrt(scale)).reshape(-1)]
    if l2:
        rows.append(np.sqrt(l2) * np.eye(t * c))
        rhs.append(np.zeros(t * c))
    if smooth:
        diff = np.eye(t)[1:] - np.eye(t)[:-1]
        rows.append(np.sqrt(smooth) * np.kron(diff, np.eye(c)))
        rhs.append(np.zeros((t - 1) * c))
    return np.vstack(rows), np.concatenate(rhs)


@pytest.mark.parametrize(("l2", "smooth"), [(0.0, 0.0), (0.05, 0.0), (0.0, 0.5), (0.01, 2.0)])
def test_the_optimum_of_the_stated_objective(tmp_path, l2, smooth):
    rig = synthetic_rig(tmp_path, c=6, v=50)
    w = generated_weights(9, 6)
    frames = (decode64(rig, w) + np.random.default_rng(3).normal(0, 0.002, (9, 50, 3))).astype(np.float32)
    fit = fit_weights(rig, frames, l2=l2, smooth=smooth)
    a, b = _stacked(rig, frames.astype(np.float64), l2, smooth)
    reference = lsq_linear(a, b, bounds=(0, 1), tol=1e-14, method="bvls").x.reshape(9, 6)
    np.testing.assert_allclose(fit.weights, reference, rtol=0, atol=1e-5)
    assert fit.converged and (fit.sweeps > 0) == (smooth > 0)
    if smooth < 1:
        assert ((fit.weights == 0) | (fit.weights == 1)).any()  # the bounds are active


def test_unbounded_is_least_squares(tmp_path):
    rig = synthetic_rig(tmp_path, c=8, v=60)
    frames = decode64(rig, np.random.default_rng(4).normal(0, 2, (5, 8))).astype(np.float32)
    frames += np.random.default_rng(5).normal(0, 0.001, frames.shape).astype(np.float32)
    fit = fit_weights(rig, frames, bounds=None)
    d = rig.deltas.reshape(8, -1).astype(np.float64).T
    expected = np.linalg.lstsq(d, (frames.reshape(5, -1) - rig.neutral.reshape(-1)).T.astype(np.float64),
                               rcond=None)[0].T
    np.testing.assert_allclose(fit.weights, expected, rtol=0, atol=1e-5)


def test_other_bounds(tmp_path):
    rig = synthetic_rig(tmp_path, c=8, v=60)
    w = np.random.default_rng(6).uniform(-1.5, 1.5, (20, 8)).clip(-1, 1).astype(np.float32)
    fit = fit_weights(rig, decode64(rig, w).astype(np.float32), bounds=(-1.0, 1.0))
    np.testing.assert_allclose(fit.weights, w, rtol=0, atol=1e-5)


def test_dependent_channels_need_l2(tmp_path):
    rig = synthetic_rig(tmp_path, c=4, v=30)
    deltas = rig.deltas.copy()
    deltas[3] = deltas[0] + deltas[1]
    twin = type(rig)(names=rig.names, neutral=rig.neutral, deltas=deltas, faces=None, source=rig.source,
                     sha256=rig.sha256)
    frames = decode64(twin, generated_weights(3, 4)).astype(np.float32)
    with pytest.raises(InputError) as e:
        fit_weights(twin, frames)
    assert str(e.value) == (f"{rig.source}: the rig's 4 deltas are not linearly independent (a channel is zero or a "
                            "mix of others): the weights are not unique; give an l2 weight > 0")
    assert fit_weights(twin, frames, l2=1e-3).weights.shape == (3, 4)


def test_frames_of_another_topology(tmp_path):
    rig = synthetic_rig(tmp_path, c=4, v=30)
    with pytest.raises(InputError) as e:
        fit_weights(rig, np.zeros((2, 29, 3), np.float32))
    assert str(e.value) == f"{rig.source}: frames of shape (29, 3) for a rig of 30 vertices"
    with pytest.raises(UsageError):
        fit_weights(rig, np.zeros((2, 30, 3), np.float32), l2=-1)
    frames = np.zeros((3, 30, 3), np.float32)
    frames[1, 4, 2] = np.nan
    with pytest.raises(UsageError) as e:
        fit_weights(rig, frames)
    assert str(e.value) == "frame 1 of the 3 to fit holds numbers that are not finite"


# --- fxh-data decode / fit: weights → vertices → weights through the CLI --------------------------

DS_NAMES = ("brow", "jaw", "lid", "smile", "pucker")
SEQUENCES = {("S1", "a"): 12, ("S1", "b"): 9, ("S2", "c"): 10}


def _weights_dataset(root):
    """A prepared weights dataset of a custom set (kit.weights_table), about a fifth of the weights at 0 and at 1."""
    rng = np.random.default_rng(11)
    sequences = {k: rng.uniform(-0.3, 1.3, (t, len(DS_NAMES))).clip(0, 1).astype(np.float32)
                 for k, t in SEQUENCES.items()}
    out = str(root / "weights")
    prepare([weights_table(str(root / "corpus"), sequences, DS_NAMES)], out, PrepareOptions(corpus="table",
                                                                                        progress=False))
    return out, {f"{s}_S_{q}": w for (s, q), w in sequences.items()}


def _rig_npz(path, names, v=40, seed=4):
    """A synthetic Audio2Face-3D .npz rig of ``names`` (metres)."""
    rng = np.random.default_rng(seed)
    neutral = rng.normal(0, 0.05, (v, 3)).astype(np.float32)
    deltas = {n: rng.normal(0, 0.004, (v, 3)).astype(np.float32) for n in names}
    np.savez(path, poseNames=["neutral", *names], neutral=neutral, rig_version="1.0", **deltas)
    return neutral, deltas


def test_cli_weights_decode_then_fit_recovers_the_weights(tmp_path):
    ds, weights = _weights_dataset(tmp_path)
    rig_names = ("SMILE", "brow", "pucker", "jaw", "lid")  # another order, another case: matched by name
    rig = str(tmp_path / "bs_skin.npz")
    neutral, deltas = _rig_npz(rig, rig_names)
    r = cli("decode", ds, "--rig", rig, "-o", str(tmp_path / "dec"), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["samples"] == 3 and doc["representation"] == {"kind": "vertices", "topology": "rig:bs_skin",
                                                             "vertices": 40}
    assert doc["derivation"]["operation"] == "decode" and doc["derivation"]["sha256"] == load_rig(rig).sha256
    decoded = PreparedDataset(str(tmp_path / "dec"))
    by_name = {n.casefold(): d for n, d in deltas.items()}
    for key, w in weights.items():
        expected = neutral.astype(np.float64) + sum(w[:, i, None, None].astype(np.float64) * by_name[n]
                                                    for i, n in enumerate(DS_NAMES))
        np.testing.assert_allclose(decoded[key].vertices, expected, rtol=0, atol=1e-6)
    r = cli("fit", str(tmp_path / "dec"), "--rig", rig, "-o", str(tmp_path / "fit"), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["representation"]["channels"] == list(rig_names) and doc["residual"]["max"] < 1e-7
    fitted = PreparedDataset(str(tmp_path / "fit"))
    derivation = fitted.manifest.derivation
    assert derivation.operation == "fit" and derivation.options == {"l2": 0.0, "smooth": 0.0, "bounds": [0.0, 1.0]}
    assert derivation.source_manifest_sha256 == decoded.manifest.manifest_sha256
    column = [rig_names.index(next(r for r in rig_names if r.casefold() == n.casefold())) for n in DS_NAMES]
    for key, w in weights.items():
        np.testing.assert_allclose(fitted[key].motion[:, column], w, rtol=0, atol=1e-5)
        assert len(derivation.residual[key]) == len(w) and max(derivation.residual[key]) < 1e-7


def test_cli_bad_rigs_are_one_line(tmp_path):
    ds, _ = _weights_dataset(tmp_path)
    rig = str(tmp_path / "short.npz")
    _rig_npz(rig, ("brow", "jaw", "lid", "smile"))
    r = cli("decode", ds, "--rig", rig, "-o", str(tmp_path / "dec"))
    assert r.returncode == 2
    assert one_line(r.stderr) == (f"fxh-data decode: error: {rig}: the rig has no channel 'pucker' (4 channels: brow, "
                                  "jaw, lid, smile)")
    assert not os.path.exists(tmp_path / "dec")
    full = str(tmp_path / "full.npz")
    _rig_npz(full, DS_NAMES)
    assert cli("decode", ds, "--rig", full, "-o", str(tmp_path / "dec"), "--quiet").returncode == 0
    other = str(tmp_path / "other.npz")
    _rig_npz(other, DS_NAMES, v=41)
    r = cli("fit", str(tmp_path / "dec"), "--rig", other, "-o", str(tmp_path / "fit"))
    assert r.returncode == 2
    assert one_line(r.stderr) == (f"fxh-data fit: error: {other}: a rig of 41 vertices; the frames of "
                                  f"{tmp_path / 'dec'} have 40")
    r = cli("fit", ds, "--rig", full, "-o", str(tmp_path / "fit"))
    assert one_line(r.stderr) == (f"fxh-data fit: error: {ds} holds weights: 5 channels of custom; fit turns "
                                  "vertices into weights")
    r = cli("decode", ds, "--flame", str(tmp_path / "none.pkl"), "-o", str(tmp_path / "f"))
    assert one_line(r.stderr).startswith(f"fxh-data decode: error: {ds} holds weights (weights: 5 channels of custom)")


def test_cli_fit_refuses_another_topology_of_the_same_vertex_count(tmp_path):
    ds, _ = _weights_dataset(tmp_path)
    neutral, faces = small_face(3, 30)
    deltas = np.random.default_rng(8).normal(0, 2, (len(DS_NAMES), 30, 3))
    for folder, tris in (("rig", faces), ("other", faces[:, [0, 2, 1]][::-1][1:])):
        os.makedirs(tmp_path / folder)
        (tmp_path / folder / "neutral.obj").write_bytes(obj_bytes(neutral, tris))
        for name, d in zip(DS_NAMES, deltas, strict=True):
            (tmp_path / folder / f"{name}.obj").write_bytes(obj_bytes(neutral + d, tris))
    assert cli("decode", ds, "--rig", str(tmp_path / "rig"), "-o", str(tmp_path / "dec")).returncode == 0
    # the same triangles, listed in another order with their corners turned: the same topology
    (tmp_path / "same").mkdir()
    for name in os.listdir(tmp_path / "rig"):
        v, f = neutral, faces[::-1][:, [1, 2, 0]]
        data = (tmp_path / "rig" / name).read_bytes()
        (tmp_path / "same" / name).write_bytes(data if name != "neutral.obj" else obj_bytes(v, f))
    assert cli("fit", str(tmp_path / "dec"), "--rig", str(tmp_path / "same"), "-o", str(tmp_path / "fit"),
               "--l2", "1e-6", "--smooth", "0.01").returncode == 0
    r = cli("fit", str(tmp_path / "dec"), "--rig", str(tmp_path / "other"), "-o", str(tmp_path / "fit2"))
    assert r.returncode == 2
    assert one_line(r.stderr) == (f"fxh-data fit: error: {tmp_path / 'other'}: another topology of 30 vertices: its "
                                  f"triangles are not those of {tmp_path / 'dec'}")


def test_cli_flame_parameters_decode(tmp_path):
    """A FLAME 2023 parameters table (DiffPoseTalk's .npz of exp and pose) decoded through a
    SYNTHETIC FLAME-format model (kit.flame_like's head, random bases; no FLAME file is shipped)."""
    from fxh_data.motion.flame import load_flame

    model_path = str(tmp_path / "flame2023.pkl")
    faces = flame_model_file(model_path)["f"]
    rng = np.random.default_rng(13)
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    exp, pose = rng.normal(0, 1, (10, 50)).astype(np.float32), rng.normal(0, 0.1, (10, 6)).astype(np.float32)
    shape = rng.normal(0, 1, 100).astype(np.float32)  # the subject's head: kept once, decoded with its frames
    np.savez(corpus / "a.npz", exp=exp, pose=pose, shape=shape)
    sf.write(str(corpus / "a.wav"), noise_audio(0.4, 16000), 16000)
    (corpus / "LIST.csv").write_text("subject,sequence,motion,kind,flame_version,audio,fps\n"
                                     "S1,a,a.npz,flame,2023,a.wav,25\n")
    ds = str(tmp_path / "params")
    prepare([str(corpus / "LIST.csv")], ds, PrepareOptions(corpus="table", progress=False))
    r = cli("decode", ds, "--flame", model_path, "-o", str(tmp_path / "dec"), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["representation"] == {"kind": "vertices", "topology": "flame", "vertices": 5023}
    source = PreparedDataset(ds)
    np.testing.assert_array_equal(source.shape("S1"), shape)
    flame = load_flame(model_path)
    expected = flame.decode(source["S1_S_a"].motion, source.manifest.motion, shape)
    assert np.abs(expected - flame.decode(source["S1_S_a"].motion, source.manifest.motion)).max() > 1e-4
    decoded = PreparedDataset(str(tmp_path / "dec"))
    np.testing.assert_allclose(decoded["S1_S_a"].vertices, expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(decoded.faces, faces)
    np.testing.assert_allclose(decoded.template("S1"), flame.decode(np.zeros((1, 56)), source.manifest.motion,
                                                                    shape)[0], rtol=0, atol=1e-6)
    r = cli("decode", ds, "--rig", str(tmp_path / "none.npz"), "-o", str(tmp_path / "dec2"))
    assert one_line(r.stderr) == (f"fxh-data decode: error: {ds} holds FLAME parameters (parameters: FLAME 2023, exp "
                                  "50, pose global+jaw (56 numbers), shape 100): decode them with --flame")


def test_cli_fit_writes_a_known_sets_weights_in_its_canonical_order(tmp_path):
    from fxh_data.motion.channels import ARKIT52

    rng = np.random.default_rng(13)
    sequences = {("S1", "a"): rng.uniform(0, 1, (6, 52)).astype(np.float32)}
    ds = str(tmp_path / "weights")
    prepare([weights_table(str(tmp_path / "corpus"), sequences, ARKIT52)], ds,
            PrepareOptions(corpus="table", progress=False))
    rig = str(tmp_path / "bs_skin.npz")
    apple = tuple(n[0].lower() + n[1:] for n in ARKIT52)[::-1]  # Apple's spelling, reversed
    _rig_npz(rig, apple, v=60)
    assert cli("decode", ds, "--rig", rig, "-o", str(tmp_path / "dec"), "--quiet").returncode == 0
    r = cli("fit", str(tmp_path / "dec"), "--rig", rig, "-o", str(tmp_path / "fit"), "--json", "--quiet")
    rep = json.loads(r.stdout)["representation"]
    assert rep["channel_set"] == "arkit52" and rep["channels"] == [n[0].lower() + n[1:] for n in ARKIT52]
    np.testing.assert_allclose(PreparedDataset(str(tmp_path / "fit"))["S1_S_a"].motion, sequences[("S1", "a")],
                               rtol=0, atol=1e-5)


def _flame_dataset(root, seed=14):
    """A prepared FLAME 2023 parameters dataset (a table of DiffPoseTalk-style .npz: exp 50, global +
    jaw pose, each subject's 100 shape coefficients), its motions per key and shapes per subject."""
    rng = np.random.default_rng(seed)
    corpus = root / "corpus"
    corpus.mkdir()
    shapes = {s: rng.normal(0, 1, 100).astype(np.float32) for s in ("S1", "S2")}
    rows, motions = ["subject,sequence,motion,kind,flame_version,audio,fps"], {}
    for subject, seq, t in (("S1", "a", 6), ("S1", "b", 5), ("S2", "c", 5)):
        exp, pose = rng.normal(0, 1, (t, 50)).astype(np.float32), rng.uniform(-0.3, 0.3, (t, 6)).astype(np.float32)
        np.savez(corpus / f"{seq}.npz", exp=exp, pose=pose, shape=shapes[subject])
        sf.write(str(corpus / f"{seq}.wav"), noise_audio(t / 25, 16000), 16000)
        rows.append(f"{subject},{seq},{seq}.npz,flame,2023,{seq}.wav,25")
        motions[f"{subject}_S_{seq}"] = np.concatenate([exp, pose], axis=1)
    (corpus / "LIST.csv").write_text("\n".join(rows) + "\n")
    out = str(root / "params")
    prepare([str(corpus / "LIST.csv")], out, PrepareOptions(corpus="table", progress=False))
    return out, motions, shapes


def test_cli_flame_decode_then_fit_recovers_the_parameters(tmp_path):
    """FLAME parameters → decode --flame → fit --flame: the same representation (exp 50, global +
    jaw, shape 100: what decode recorded), every subject's shape, the parameters to 1e-5, the
    residual per frame; through a SYNTHETIC FLAME-format model (kit.flame_model_file)."""
    model = str(tmp_path / "flame2023.pkl")
    flame_model_file(model)
    ds, motions, shapes = _flame_dataset(tmp_path)
    assert cli("decode", ds, "--flame", model, "-o", str(tmp_path / "dec"), "--quiet").returncode == 0
    decoded = PreparedDataset(str(tmp_path / "dec"))
    assert decoded.manifest.derivation.options == {"source_representation": PreparedDataset(ds).manifest.motion
                                                   .to_json()}
    r = cli("fit", str(tmp_path / "dec"), "--flame", model, "-o", str(tmp_path / "fit"), "--json", "-j", "2")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    source = PreparedDataset(ds).manifest.motion
    assert doc["representation"] == source.to_json() and source.describe() == (
        "parameters: FLAME 2023, exp 50, pose global+jaw (56 numbers), shape 100")
    assert doc["frames"] == 16 and doc["residual"]["max"] < 1e-6
    fitted = PreparedDataset(str(tmp_path / "fit"))
    derivation = fitted.manifest.derivation
    assert derivation.operation == "fit" and derivation.source_manifest_sha256 == decoded.manifest.manifest_sha256
    assert derivation.options == {"exp": 50, "pose_joints": ["global", "jaw"], "shape": 100, "version": "2023"}
    for subject, shape in shapes.items():
        np.testing.assert_allclose(fitted.shape(subject), shape, rtol=0, atol=1e-5)
    for key, params in motions.items():
        np.testing.assert_allclose(fitted[key].motion, params, rtol=0, atol=1e-5)
        assert len(derivation.residual[key]) == len(params) and max(derivation.residual[key]) < 1e-6
    assert cli("validate", str(tmp_path / "fit")).returncode == 0
    # given options over the recorded ones: expression only, the mean head, recorded as FLAME 2020
    r = cli("fit", str(tmp_path / "dec"), "--flame", model, "-o", str(tmp_path / "fit2"), "--json", "--exp", "10",
            "--pose-joints", "none", "--shape", "0", "--flame-version", "2020")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["representation"]["channels"] == [f"exp_{i:03d}" for i in range(10)]
    assert doc["representation"]["version"] == "2020" and doc["residual"]["max"] > 1e-3  # a poorer fit, reported


def test_cli_flame_fit_refuses_another_topology(tmp_path):
    import pickle

    model = str(tmp_path / "flame2023.pkl")
    arrays = flame_model_file(model)
    ds, _, _ = _flame_dataset(tmp_path)
    other = str(tmp_path / "other.pkl")  # the same model, other triangles: decodes to another topology
    with open(other, "wb") as f:
        pickle.dump(dict(arrays, f=arrays["f"][:, [0, 2, 1]][1:]), f, protocol=2)
    assert cli("decode", ds, "--flame", other, "-o", str(tmp_path / "dec"), "--quiet").returncode == 0
    r = cli("fit", str(tmp_path / "dec"), "--flame", model, "-o", str(tmp_path / "fit"))
    assert r.returncode == 2
    assert one_line(r.stderr) == (f"fxh-data fit: error: {model}: another topology of 5023 vertices: its triangles "
                                  f"are not those of {tmp_path / 'dec'}")
    weights, _ = _weights_dataset(tmp_path)
    rig = str(tmp_path / "bs_skin.npz")
    _rig_npz(rig, DS_NAMES)
    assert cli("decode", weights, "--rig", rig, "-o", str(tmp_path / "dec40"), "--quiet").returncode == 0
    r = cli("fit", str(tmp_path / "dec40"), "--flame", model, "-o", str(tmp_path / "fit"))
    assert one_line(r.stderr) == (f"fxh-data fit: error: {model}: FLAME's topology has 5023 vertices; the frames of "
                                  f"{tmp_path / 'dec40'} have 40")
    r = cli("fit", str(tmp_path / "dec"), "--flame", model, "-o", str(tmp_path / "fit"), "--l2", "0.1")
    assert one_line(r.stderr) == "fxh-data fit: error: --l2: --rig options"
    r = cli("fit", str(tmp_path / "dec40"), "--rig", rig, "-o", str(tmp_path / "fit"), "--exp", "10")
    assert one_line(r.stderr) == "fxh-data fit: error: --exp: --flame options"
    r = cli("fit", str(tmp_path / "dec"), "--flame", model, "-o", str(tmp_path / "fit"), "--pose-joints", "jaw,nose")
    assert one_line(r.stderr) == ("fxh-data fit: error: argument --pose-joints: 'jaw,nose': expected FLAME joints of "
                                  "global, neck, jaw, eye_left, eye_right, each once, comma-separated (or none) (see "
                                  "fxh-data fit --help)")
    r = cli("fit", ds, "--flame", model, "-o", str(tmp_path / "fit"))
    assert one_line(r.stderr) == (f"fxh-data fit: error: {ds} holds parameters: FLAME 2023, exp 50, pose global+jaw "
                                  "(56 numbers), shape 100; fit turns vertices into FLAME parameters")
    assert not os.path.exists(tmp_path / "fit")
