
import json
import os
import pickle

import numpy as np
import pytest
from conftest import corpus_archives

from fxh_cli.data import main
from fxh_data.dataset.manifest import MANIFEST, load_manifest
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.records import Manifest, SampleRecord
from fxh_data.errors import DatasetError


def test_random_access_is_zero_copy(prepared):
    ds = PreparedDataset(prepared)
    keys = ds.keys()
    s = ds[keys[-1]]
    assert isinstance(s.vertices, np.memmap) and not s.vertices.flags.writeable
    base = ds._maps[s.meta.shard]
    assert np.shares_memory(s.vertices, base) and np.shares_memory(s.audio, base)
    assert s.vertices.ctypes.data % 64 == 0 and s.audio.ctypes.data % 64 == 0
    assert ds[len(keys) - 1].key == keys[-1]
    with pytest.raises(KeyError):
        ds["F9_01"]


def test_splits_follow_the_presets(prepared):
    ds = PreparedDataset(prepared)
    # faceXhubert: sentence 1, 2, 41, 42, 43 train; 39, 79 test; none val in this corpus
    assert all(ds[k].sentence in (1, 2, 41, 42, 43) for k in ds.split("train"))
    assert {ds[k].sentence for k in ds.split("test")} == {39, 79}
    assert ds.split("val") == []
    # codetalker: emotional only, test-A on its six training subjects (F3, M4 here), test-B otherwise
    assert {k for k in ds.split("test-A", "codetalker")} == {"M4_79", "F3_79"}
    assert ds.split("test-B", "codetalker") == ["F1_79"]
    assert set(ds.split("train", "codetalker")) == {"F3_41", "M4_41", "M4_42", "M4_43"}


def test_templates_and_faces(prepared):
    ds = PreparedDataset(prepared)
    assert ds.faces.shape == (46068, 3)
    for subject in ds.subjects:
        raw = ds.template(subject, raw=True)
        assert raw.shape == (23370, 3) and raw.dtype == np.float64
        np.testing.assert_allclose(ds.to_raw(subject, ds.template(subject)), raw, rtol=0, atol=1e-6 * np.abs(raw).max())


def test_torch_dataset(prepared):
    torch = pytest.importorskip("torch")
    from fxh_data.dataset.torch_dataset import TorchDataset

    td = TorchDataset(prepared, split="train")
    item = td[0]
    t = item["vertices"].shape[0]
    assert item["vertices"].shape == (t, 23370, 3) and item["vertices"].dtype == torch.float32
    assert item["audio"].shape == (t * 640,)
    assert td.subjects[item["subject"]] == PreparedDataset(prepared)[item["key"]].subject
    loader = torch.utils.data.DataLoader(td, batch_size=None, shuffle=False)
    assert sum(1 for _ in loader) == len(td)


CHANGED = "{} changed since it was opened (rebuilt by prepare?): reopen it"


def _rebuild(sources: list[str], out: str, *options: str) -> None:
    """``prepare --force`` into ``out``, in shards of the ``prepared`` fixture's size."""
    assert main(["prepare", *sources, "-o", out, "--force", "--quiet", "-j", "1", "--shard-mb", "3", *options]) == 0


def test_a_folder_rebuilt_under_a_reader_is_never_decoded_with_the_old_manifest(tiny_corpus, prepared_copy):
    ds = PreparedDataset(prepared_copy)
    first = ds[0]
    vertices, raw = np.array(first.vertices), ds.to_raw(first.subject, first.vertices)
    last = ds.keys()[-1]
    assert ds.manifest.samples[-1].shard != first.meta.shard  # one shard mapped, one not yet
    old_stats = ds.stats(first.subject)
    sizes = [sh.size for sh in ds.manifest.shards]
    # another recipe: the same shards' sizes, other statistics (the old reader decoded it silently)
    _rebuild(corpus_archives(tiny_corpus), prepared_copy, "--recipe", "isotropic")
    fresh = PreparedDataset(prepared_copy)
    assert [sh.size for sh in fresh.manifest.shards] == sizes
    assert not np.array_equal(fresh.stats(first.subject).scale, old_stats.scale)
    # the shard mapped before the rebuild still reads the build that was opened, exactly
    assert np.array_equal(ds[0].vertices, vertices) and np.array_equal(ds.to_raw(first.subject, ds[0].vertices), raw)
    with pytest.raises(DatasetError) as err:
        ds[last]
    assert str(err.value) == CHANGED.format(prepared_copy)
    # a DataLoader worker's copy (spawn, forkserver) maps nothing yet: every read is refused
    worker = pickle.loads(pickle.dumps(ds))
    for read in (lambda: worker[0], lambda: worker[last], lambda: worker.faces, lambda: worker.template("F1")):
        with pytest.raises(DatasetError) as err:
            read()
        assert str(err.value) == CHANGED.format(prepared_copy)


def test_a_folder_rebuilt_with_fewer_samples_under_a_torch_dataset(tiny_corpus, prepared_copy):
    pytest.importorskip("torch")
    from fxh_data.dataset.torch_dataset import TorchDataset

    td = TorchDataset(prepared_copy)
    td[0]
    worker = pickle.loads(pickle.dumps(td))  # sent before the rebuild, read after it
    archives = corpus_archives(tiny_corpus)
    _rebuild([archives[0], archives[-1]], prepared_copy)  # faces01.tgz and rest.tgz: one subject
    assert len(PreparedDataset(prepared_copy)) < len(td)
    for read in (lambda: td[len(td) - 1], lambda: worker[0], lambda: pickle.loads(pickle.dumps(td))[0]):
        with pytest.raises(DatasetError) as err:
            read()
        assert str(err.value) == CHANGED.format(prepared_copy)


def test_a_shard_of_another_size_or_kind_is_one_line(prepared_copy):
    ds = PreparedDataset(prepared_copy)
    shard = ds.manifest.shards[-1]
    path = os.path.join(prepared_copy, shard.name)
    os.truncate(path, shard.size - 512)  # damaged before it was opened
    ds = PreparedDataset(prepared_copy)
    with pytest.raises(DatasetError) as err:
        ds[-1]
    assert str(err.value) == (f"{path}: {shard.size - 512} bytes, the manifest says {shard.size}; "
                              f"fxh-data validate {prepared_copy} tells more")
    os.remove(path)
    os.mkfifo(path)  # never opened: a FIFO would block the reader for ever
    with pytest.raises(DatasetError) as err:
        PreparedDataset(prepared_copy)[-1]
    assert str(err.value) == f"{path}: fifo, not read; fxh-data validate {prepared_copy} tells more"
    os.remove(path)
    with pytest.raises(DatasetError) as err:
        PreparedDataset(prepared_copy)[-1]
    assert str(err.value) == f"{path}: missing; fxh-data validate {prepared_copy} tells more"


def test_records_are_read_without_a_shard(prepared_copy):
    """``records`` and ``record(key)`` answer from the manifest alone: with every shard removed
    after opening they still do, while ``sample(key)`` is the one line that the shard changed."""
    ds = PreparedDataset(prepared_copy)
    keys = ds.keys()
    with open(os.path.join(prepared_copy, MANIFEST), "rb") as f:
        listed = json.load(f)["samples"]
    for name in {sh.name for sh in ds.manifest.shards}:
        os.remove(os.path.join(prepared_copy, name))
    assert [r.key for r in ds.records] == keys == [s["key"] for s in listed]
    assert [r.to_json() for r in ds.records] == listed
    last = ds.record(keys[-1])
    assert isinstance(last, SampleRecord) and last == ds.records[-1]
    assert (last.subject, last.frames, last.emotion) == (listed[-1]["subject"], listed[-1]["frames"],
                                                         listed[-1]["emotion"])
    with pytest.raises(KeyError):
        ds.record("F9_01")
    with pytest.raises(DatasetError) as err:
        ds.sample(keys[-1])
    assert str(err.value) == CHANGED.format(prepared_copy)


def test_a_sample_carries_its_typed_record_and_a_manifest_opens_its_folder(prepared):
    m = load_manifest(prepared)
    ds = PreparedDataset(m)
    assert ds.manifest is m and ds.folder == prepared
    s = ds.sample(ds.keys()[0])
    assert s.meta is ds.record(s.key) and s.meta.shard == m.samples[0].shard
    assert pickle.loads(pickle.dumps(ds))[s.key].meta == s.meta
    with pytest.raises(DatasetError, match="^PreparedDataset: a Manifest opens the folder load_manifest read it from"):
        PreparedDataset(Manifest.from_json(m.to_json()))


def test_a_damaged_templates_file_is_one_line(prepared_copy, tmp_path):
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.errors import DatasetError

    np.save(os.path.join(prepared_copy, "templates.npz"), np.zeros(3))
    os.replace(os.path.join(prepared_copy, "templates.npz.npy"), os.path.join(prepared_copy, "templates.npz"))
    with pytest.raises(DatasetError, match="not an .npz archive of templates"):
        PreparedDataset(prepared_copy)
