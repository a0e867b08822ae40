"""Hugging Face ``datasets`` on fxh shards with fxh's features: every sample equals fxh's reader."""

import io
import os
import tarfile

import numpy as np
import pytest

datasets = pytest.importorskip("datasets")

from conftest import corpus_archives  # noqa: E402
from readme_code import readme_python  # noqa: E402

from fxh_data.dataset import hf as fxh_hf  # noqa: E402
from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402

BIWI_VERTICES = 23370
ARRAYS = ["vertices.npy", "offsets.npy", "audio.npy", "framestats.npy"]


@pytest.fixture(autouse=True)
def hf_cache(tmp_path, monkeypatch):
    """Arrow caches in the test's folder, never the user's ~/.cache."""
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", str(tmp_path / "hf-cache"))
    datasets.disable_progress_bars()


def shards(folder: str) -> list[str]:
    return [os.path.join(folder, sh.name) for sh in PreparedDataset(folder).manifest.shards]


def load_with_features(folder: str):
    hf = datasets.load_dataset("webdataset", data_files={"train": shards(folder)}, split="train",
                               features=fxh_hf.features(folder))
    return hf.with_format("numpy", columns=[c for c in ARRAYS if c in hf.column_names], output_all_columns=True,
                          dtype=None)  # each array's own dtype (the numpy format's default casts floats to float32)


def tar_arrays(folder: str) -> dict[str, dict[str, np.ndarray]]:
    """Every .npy member of every shard read with tarfile and numpy: key → member → array."""
    out: dict = {}
    for path in shards(folder):
        with tarfile.open(path) as tf:
            for m in tf.getmembers():
                key, member = m.name.split(".", 1)
                if member.endswith(".npy"):
                    out.setdefault(key, {})[member] = np.load(io.BytesIO(tf.extractfile(m).read()), allow_pickle=False)
    return out


def test_features_declare_each_member_as_an_array_of_its_dtype(prepared):
    f = fxh_hf.features(prepared)
    assert list(f) == ["vertices.npy", "audio.npy", "json", "__key__", "__url__"]
    assert f["vertices.npy"] == datasets.Array3D((None, BIWI_VERTICES, 3), "float32")
    assert f["audio.npy"] == datasets.List(datasets.Value("float32"))
    assert f["json"]["frames"] == datasets.Value("int64") and f["json"]["mismatch_s"] == datasets.Value("float64")
    assert f["json"]["subject"] == datasets.Value("string")


def test_every_sample_loads_equal_to_the_reader(prepared):
    hf = load_with_features(prepared)
    ds = PreparedDataset(prepared)
    assert list(hf["__key__"]) == ds.keys()
    for row in hf:
        s = ds[row["__key__"]]
        assert row["vertices.npy"].dtype == np.float32 and row["audio.npy"].dtype == np.float32
        assert np.array_equal(row["vertices.npy"], s.vertices)
        assert np.array_equal(row["audio.npy"], s.audio_full)
        meta = row["json"]
        assert (meta["key"], meta["subject"], meta["sentence"], meta["emotion"], meta["frames"]) == \
               (s.key, s.subject, s.sentence, s.emotion, len(s.vertices))
        assert tuple(meta["audio_aligned"]) == s.meta.audio_aligned and meta["mismatch_s"] == s.meta.mismatch_s


def test_float16_offsets_and_codetalker_framestats_load_exactly(tiny_corpus, tmp_path):
    folder = str(tmp_path / "f16")
    prepare(corpus_archives(tiny_corpus), folder,
            PrepareOptions(progress=False, recipe="codetalker", vertex_dtype="float16"))
    f = fxh_hf.features(folder)
    assert f["offsets.npy"] == datasets.Array3D((None, BIWI_VERTICES, 3), "float16")
    assert f["framestats.npy"] == datasets.Array2D((None, 4), "float64")
    hf = load_with_features(folder)
    ds = PreparedDataset(folder)
    members = tar_arrays(folder)
    assert list(hf["__key__"]) == ds.keys() == sorted(members)
    for row in hf:
        key = row["__key__"]
        for name in ("offsets.npy", "audio.npy", "framestats.npy"):
            expected = members[key][name]
            assert row[name].dtype == expected.dtype and np.array_equal(row[name], expected), (key, name)
        s = ds[key]
        assert np.array_equal(row["framestats.npy"], s.framestats)
        assert np.array_equal(row["offsets.npy"].astype(np.float32) + s.template, s.vertices)


def test_load_gives_a_split_in_its_order(prepared):
    ds = PreparedDataset(prepared)
    for split, preset in (("test", None), ("train", None), ("test-B", "codetalker")):
        keys = ds.split(split, preset)
        hf = fxh_hf.load(prepared, split=split, preset=preset)
        assert list(hf["__key__"]) == keys, (split, preset)
    assert len(fxh_hf.load(prepared)) == len(ds)


def test_the_readme_example_runs_as_written(prepared, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.mkdir("demo")
    os.symlink(prepared, "demo/prepared")
    ns: dict = {}
    exec(compile(readme_python("Hugging Face `datasets`"), "README.md (Hugging Face datasets)", "exec"), ns)
    ds = PreparedDataset(prepared)
    assert list(ns["hf"]["__key__"]) == ds.keys()  # the shard pattern resolves in key order
    first = ds[ds.keys()[0]]
    assert np.array_equal(ns["hf"][0]["vertices.npy"], first.vertices)
    assert list(ns["test"]["__key__"]) == ds.split("test")


def test_a_weights_dataset_loads_with_its_motion_and_channel_names(tmp_path):
    from kit import weights_table

    rng = np.random.default_rng(4)
    names = ("brow", "jaw", "lid")
    sequences = {("S1", "a"): rng.uniform(0, 1, (9, 3)).astype(np.float32),
                 ("S1", "b"): rng.uniform(0, 1, (7, 3)).astype(np.float32)}
    out = str(tmp_path / "ds")
    prepare([weights_table(str(tmp_path / "corpus"), sequences, names)], out,
            PrepareOptions(corpus="table", progress=False))
    features = fxh_hf.features(out)
    assert features["motion.npy"] == datasets.Array2D((None, 3), "float32")
    hf = fxh_hf.load(out).with_format("numpy", columns=["motion.npy"], output_all_columns=True, dtype=None)
    ds = PreparedDataset(out)
    assert hf["__key__"] == ds.keys()
    for row in hf:
        np.testing.assert_array_equal(row["motion.npy"], ds[row["__key__"]].motion)
        assert row["json"]["representation"]["channels"] == list(names)
