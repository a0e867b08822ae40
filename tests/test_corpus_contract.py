"""The corpus contract: a corpus is one file, registered in the registry or through the entry
point group ``fxh.corpora``, and prepare, validate and the reader take it with no other change."""

from __future__ import annotations

import importlib
import sys
import textwrap

import numpy as np
import pytest
from kit import frames_around, noise_audio, ply_ascii, small_face, wav_bytes

import fxh_data.corpora as registry
from fxh_cli.data import main
from fxh_data.reader import PreparedDataset

# A corpus that no fxh module knows: one flat folder of <S>-<seq>.npy (T, V, 3), <S>-<seq>.wav
# and <S>.ply. This text is the whole of it.
CORPUS_MODULE = '''
import re

from fxh_data.corpora import ARRAY, AUDIO, TEMPLATE, Corpus, Entry, Unknown, register, valid_sequence_name

_SEQUENCE = re.compile(r"(?:^|/)([A-Za-z0-9]+)-([^/-]+)\\.(npy|wav)$")
_TEMPLATE = re.compile(r"(?:^|/)([A-Za-z0-9]+)\\.ply$")


{decorator}
class FlatFolder(Corpus):
    name = "{name}"
    layout = "one folder of <S>-<seq>.npy (T, V, 3), <S>-<seq>.wav and <S>.ply"
    split_presets = ("faceXhubert",)

    def classify(self, path):
        if m := _SEQUENCE.search(path):
            if not valid_sequence_name(m[2]):
                return Unknown(f"sequence {{m[2]!r}} is not 01-40 or e01-e40")
            return Entry(ARRAY if m[3] == "npy" else AUDIO, m[1], m[2])
        if m := _TEMPLATE.search(path):
            return Entry(TEMPLATE, m[1])
        return None
'''


@pytest.fixture
def clean_registry(monkeypatch):
    """The registry as fxh ships it, restored afterwards."""
    registry.corpora()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_loaded", True)
    return monkeypatch


def _flat_corpus(root) -> dict[str, np.ndarray]:
    template, faces = small_face(seed=7, n=26)
    root.mkdir()
    (root / "S1.ply").write_bytes(ply_ascii(template, faces))
    frames = {}
    for i, seq in enumerate(["01", "e02"]):
        frames[seq] = frames_around(template, 10 + i, seed=i)
        np.save(root / f"S1-{seq}.npy", frames[seq])
        (root / f"S1-{seq}.wav").write_bytes(wav_bytes(noise_audio((10 + i) / 25, 16000, seed=i), 16000))
    (root / "S1-99.npy").write_bytes(b"")  # a name the corpus refuses
    (root / "notes.txt").write_text("not part of the corpus")
    return {"template": template, **frames}


def _prepare_validate_read(tmp_path, name: str, expected: dict[str, np.ndarray]) -> None:
    out = tmp_path / "ds"
    assert main(["prepare", "--from", name, str(tmp_path / "flat"), "-o", str(out), "--quiet", "-j", "1"]) == 0
    assert main(["validate", str(out), "--quiet"]) == 0
    ds = PreparedDataset(str(out))
    m = ds.manifest
    assert m["corpus"] == name and ds.keys() == ["S1_01", "S1_42"]
    assert [(r["source"], r["reason"]) for r in m["rejected"]] == [("flat/S1-99.npy", "unknown_name")]
    assert m["ignored"][0]["examples"] == ["flat/notes.txt"]
    t64 = expected["template"]
    for key, seq in (("S1_01", "01"), ("S1_42", "e02")):
        want = ((expected[seq].astype(np.float64) - t64.mean(0)) / (t64.max(0) - t64.min(0))).astype(np.float32)
        np.testing.assert_allclose(np.asarray(ds[key].vertices), want, rtol=0, atol=1e-7)  # float32 rounding
        assert len(ds[key].vertices) == len(expected[seq])
    assert m["splits"]["faceXhubert"]["train"] == ["S1_01", "S1_42"]


def test_a_corpus_in_one_file_registered_in_the_registry(tmp_path, clean_registry):
    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "flat_registered.py").write_text(
        CORPUS_MODULE.format(decorator="@register", name="flatfolder"))
    clean_registry.syspath_prepend(str(tmp_path / "mod"))
    importlib.import_module("flat_registered")
    clean_registry.delitem(sys.modules, "flat_registered")
    expected = _flat_corpus(tmp_path / "flat")
    _prepare_validate_read(tmp_path, "flatfolder", expected)


def test_a_corpus_in_one_file_registered_through_an_entry_point(tmp_path, clean_registry):
    site = tmp_path / "site"
    (site / "fxh_flat-1.0.dist-info").mkdir(parents=True)
    (site / "flat_plugin.py").write_text(CORPUS_MODULE.format(decorator="", name="flatplugin"))
    (site / "fxh_flat-1.0.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: fxh-flat\nVersion: 1.0\n")
    (site / "fxh_flat-1.0.dist-info" / "entry_points.txt").write_text(
        textwrap.dedent("""\
            [fxh.corpora]
            flatplugin = flat_plugin:FlatFolder
            """))
    clean_registry.syspath_prepend(str(site))
    clean_registry.setattr(registry, "_loaded", False)  # the next lookup reads the entry points
    clean_registry.delitem(sys.modules, "flat_plugin", raising=False)
    assert "flatplugin" in registry.corpora()
    expected = _flat_corpus(tmp_path / "flat")
    _prepare_validate_read(tmp_path, "flatplugin", expected)
    sys.modules.pop("flat_plugin", None)


def test_the_built_in_corpora_come_from_the_registry():
    known = registry.corpora()
    assert set(known) >= {"biwi", "vocaset", "faceformer", "meshseq"}
    assert known["biwi"].raw_units == "mm" and known["vocaset"].raw_units == "m"
    assert (known["vocaset"].source_fps, known["vocaset"].default_fps) == (60, 30)
    with pytest.raises(ValueError, match="unknown corpus 'nope'; choose one of"):
        registry.get_corpus("nope")
