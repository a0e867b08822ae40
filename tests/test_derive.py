"""``derive_dataset``: a new prepared dataset of another's samples, its motion replaced. A weights
dataset decoded by a synthetic linear rig (random neutral and deltas, made here) gives a vertex
dataset equal to an independent numpy computation, with the same samples, audio, identity and
splits, the derivation recorded, and validate passing; the output folder rules are prepare's."""

import hashlib
import json
import os

import numpy as np
import pytest
from kit import weights_table

from fxh_data.dataset.manifest import MANIFEST
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.records import Derivation
from fxh_data.errors import DatasetError
from fxh_data.motion.representation import Representation
from fxh_data.prepare.derive import derive_dataset
from fxh_data.prepare.pipeline import PrepareOptions, prepare

NAMES = ("brow", "jaw", "lid", "smile")
V = 7
SEQUENCES = {("S1", "a"): 12, ("S1", "b"): 9, ("S2", "c"): 10}
SPLITS = {("S1", "a"): "train", ("S1", "b"): "val", ("S2", "c"): "train"}


@pytest.fixture(scope="module")
def weights_dataset(tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("derive")
    rng = np.random.default_rng(5)
    sequences = {k: rng.uniform(0, 1, (t, len(NAMES))).astype(np.float32) for k, t in SEQUENCES.items()}
    out = str(root / "weights")
    prepare([weights_table(str(root / "corpus"), sequences, NAMES, splits=SPLITS)], out,
            PrepareOptions(corpus="table", progress=False))
    return out


def _rig(seed: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic linear rig: neutral (V, 3) and one delta (V, 3) per channel, metres."""
    rng = np.random.default_rng(seed)
    return rng.normal(0, 0.1, (V, 3)), rng.normal(0, 0.01, (len(NAMES), V, 3))


def _decode_derivation(source: PreparedDataset) -> Derivation:
    return Derivation(operation="decode", source_manifest_sha256=source.manifest.manifest_sha256,
                      file="rig.npz", sha256=hashlib.sha256(b"synthetic rig").hexdigest(), options={"rig": "linear"})


def test_a_weights_dataset_decoded_by_a_linear_rig_is_a_vertex_dataset_equal_to_numpy(weights_dataset, tmp_path):
    source = PreparedDataset(weights_dataset)
    neutral, deltas = _rig()
    rep = Representation.vertices_of(V, "synthetic-rig")
    derivation = _decode_derivation(source)
    faces = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    out = str(tmp_path / "vertices")
    result = derive_dataset(source, out, rep,
                            lambda s: neutral + np.tensordot(s.motion.astype(np.float64), deltas, axes=1),
                            derivation, template=lambda subject: neutral, faces=faces)
    assert result.report.ok and result.report.checked["samples"] == 3
    ds = PreparedDataset(out)
    m = ds.manifest
    assert m.motion == rep and m.vertices == V and m.normalisation.recipe == "none"
    assert m.derivation == derivation
    assert json.load(open(os.path.join(out, MANIFEST)))["derivation"]["operation"] == "decode"
    assert m.splits == source.manifest.splits and m.default_split == source.manifest.default_split
    assert m.splits["given"] == {"train": ["S1_S_a", "S2_S_c"], "val": ["S1_S_b"]}
    flat = deltas.reshape(len(NAMES), -1)
    for key in source.keys():
        s, d = source[key], ds[key]
        want = (neutral.reshape(1, -1) + s.motion.astype(np.float64) @ flat).reshape(-1, V, 3).astype(np.float32)
        np.testing.assert_allclose(d.vertices, want, rtol=0, atol=1e-7)
        np.testing.assert_array_equal(d.audio_full, s.audio_full)
        a, b = d.meta.to_json(), s.meta.to_json()
        for name in ("shard", "members", "source_order"):
            a.pop(name, None), b.pop(name, None)
        assert a == b  # identity, lengths, alignment: the source's
    np.testing.assert_array_equal(ds.template("S2", raw=True), neutral)
    np.testing.assert_array_equal(ds.faces, faces)


def test_a_vertex_dataset_fitted_back_to_weights_records_its_residual(weights_dataset, tmp_path):
    source = PreparedDataset(weights_dataset)
    neutral, deltas = _rig()
    vertices = str(tmp_path / "vertices")
    derive_dataset(source, vertices, Representation.vertices_of(V),
                   lambda s: neutral + np.tensordot(s.motion.astype(np.float64), deltas, axes=1),
                   _decode_derivation(source), template=lambda subject: neutral)
    decoded = PreparedDataset(vertices)
    flat = deltas.reshape(len(NAMES), -1)
    residual = {}

    def fit(s):
        w, *_ = np.linalg.lstsq(flat.T, (s.vertices.astype(np.float64) - neutral).reshape(len(s.vertices), -1).T,
                                rcond=None)
        back = neutral + np.tensordot(w.T, deltas, axes=1)
        residual[s.key] = np.sqrt(((back - s.vertices) ** 2).sum(-1).mean(-1))
        return w.T, residual[s.key]

    channels = source.manifest.motion
    fitted = derive_dataset(decoded, str(tmp_path / "fitted"), channels, fit,
                            Derivation(operation="fit", source_manifest_sha256=decoded.manifest.manifest_sha256,
                                       file="rig.npz", sha256="0" * 64, options={"l2": 0.0}))
    ds = PreparedDataset(str(tmp_path / "fitted"))
    assert fitted.report.ok and ds.manifest.motion == channels
    assert ds.manifest.derivation.residual == {k: tuple(v.tolist()) for k, v in residual.items()}
    assert max(max(v) for v in residual.values()) < 1e-6  # noise-free: the float32 rounding of the vertices
    for key in source.keys():
        np.testing.assert_allclose(ds[key].motion, source[key].motion, rtol=0, atol=1e-5)


def test_the_output_folder_follows_prepares_rules(weights_dataset, tmp_path):
    source = PreparedDataset(weights_dataset)
    neutral, deltas = _rig()
    rep = Representation.vertices_of(V)

    def run(out, **kw):
        return derive_dataset(source, out, rep, lambda s: np.tensordot(s.motion, deltas, axes=1) + neutral,
                              _decode_derivation(source), template=lambda subject: neutral, **kw)

    other = tmp_path / "someone"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty and not an fxh dataset folder"):
        run(str(other))
    assert sorted(os.listdir(other)) == ["notes.txt"]
    out = str(tmp_path / "derived")
    run(out)
    with pytest.raises(DatasetError, match=f"^{out}: holds an fxh dataset already; force=True"):
        run(out)
    assert run(out, force=True).report.ok
    # a run killed mid-write (its work folder there, no manifest yet) is started again without force
    os.remove(os.path.join(out, "manifest.json"))
    os.mkdir(os.path.join(out, ".fxh-work"))
    assert run(out).report.ok and not os.path.exists(os.path.join(out, ".fxh-work"))
    with pytest.raises(DatasetError, match="must lie outside its source"):
        run(os.path.join(weights_dataset, "inside"))
    with pytest.raises(DatasetError, match=r"^S1_S_a: the transform gave float64 \(12, 7\), expected \(12, 7, 3\)"):
        derive_dataset(source, str(tmp_path / "bad"), rep, lambda s: np.zeros((len(s.motion), V)),
                       _decode_derivation(source), template=lambda subject: neutral)
    assert not os.path.exists(tmp_path / "bad")


def test_flame_parameters_derived_keep_each_subjects_shape(weights_dataset, tmp_path):
    source = PreparedDataset(weights_dataset)
    rep = Representation.flame("2020", 4, (), shape=3)
    shapes = {"S1": np.array([0.5, -1.0, 2.0]), "S2": np.array([1.0, 0.0, -0.25])}
    out = str(tmp_path / "flame")
    derivation = Derivation(operation="fit", source_manifest_sha256=source.manifest.manifest_sha256,
                            file="generic_model.pkl", sha256="1" * 64, options={})
    result = derive_dataset(source, out, rep, lambda s: s.motion, derivation, shapes=shapes.__getitem__)
    ds = PreparedDataset(out)
    assert result.report.ok and ds.manifest.motion == rep
    for subject, shape in shapes.items():
        np.testing.assert_array_equal(ds.shape(subject), shape.astype(np.float32))
    np.testing.assert_array_equal(ds["S1_S_a"].motion, source["S1_S_a"].motion)
    with pytest.raises(DatasetError, match=r"^shapes\('S1'\): shape coefficients float64 \(2,\), expected \(3,\) "):
        derive_dataset(source, str(tmp_path / "bad"), rep, lambda s: s.motion, derivation,
                       shapes=lambda subject: np.zeros(2))
