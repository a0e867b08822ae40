
import numpy as np
import pytest

from fxh_data.reader import PreparedDataset


def test_random_access_is_zero_copy(prepared):
    ds = PreparedDataset(prepared)
    keys = ds.keys()
    s = ds[keys[-1]]
    assert isinstance(s.vertices, np.memmap) and not s.vertices.flags.writeable
    base = ds._maps[s.meta["shard"]]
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
    from fxh_data.torch_dataset import TorchDataset

    td = TorchDataset(prepared, split="train")
    item = td[0]
    t = item["vertices"].shape[0]
    assert item["vertices"].shape == (t, 23370, 3) and item["vertices"].dtype == torch.float32
    assert item["audio"].shape == (t * 640,)
    assert td.subjects[item["subject"]] == PreparedDataset(prepared)[item["key"]].subject
    loader = torch.utils.data.DataLoader(td, batch_size=None, shuffle=False)
    assert sum(1 for _ in loader) == len(td)
