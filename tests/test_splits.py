"""Split presets: the field's protocols as reusable rules (docs/facts.md §3), and each corpus
bringing its own presets."""

import json
import os

import pytest
from conftest import corpus_archives

import fxh_data.corpora as registry
from fxh_cli.data import main
from fxh_data.corpora import corpora, register
from fxh_data.corpora.biwi import BIWI, SUBJECTS
from fxh_data.prepare.splits import (
    CODETALKER,
    FACEXHUBERT,
    VOCASET,
    VOCASET_SUBJECTS,
    SplitPreset,
    make_splits,
    splits_for,
)

VOCA_NAMES = [s for part in VOCASET_SUBJECTS.values() for s in part]


def _grid(subjects, sentences=range(1, 81)):
    return [(f"{s}_{n:02d}", s, n) for s in subjects for n in sentences]


def _counts(splits: dict[str, list[str]]) -> dict[str, int]:
    return {name: len(keys) for name, keys in splits.items()}


def test_the_biwi_protocols_place_what_the_papers_say():
    biwi = _grid(SUBJECTS)
    assert _counts(make_splits(FACEXHUBERT, biwi)) == {"train": 14 * 72, "val": 14 * 4, "test": 14 * 4}
    ct = make_splits(CODETALKER, biwi)
    assert _counts(ct) == {"train": 6 * 32, "val": 6 * 4, "test-A": 6 * 4, "test-B": 8 * 4}
    assert sorted({k.split("_")[0] for k in ct["test-B"]}) == ["F1", "F5", "F6", "F7", "F8", "M1", "M2", "M6"]
    assert ct["val"][:4] == ["F2_73", "F2_74", "F2_75", "F2_76"]  # e33–e36
    voca = make_splits(VOCASET, _grid(VOCA_NAMES + ["F1"]))
    assert _counts(voca) == {"train": 8 * 40, "val": 2 * 20, "test": 2 * 20}
    assert voca["val"][0] == "FaceTalk_170811_03275_TA_21"


def test_each_corpus_returns_its_presets_and_biwis_rules_know_no_vocaset_subject():
    presets = {name: [p.name for p in c.split_presets] for name, c in corpora().items()}
    assert presets == {"artalk": [], "biwi": ["faceXhubert", "codetalker"],
                       "faceformer": ["faceXhubert", "codetalker", "vocaset"], "livelink": [],
                       "meshseq": ["faceXhubert", "codetalker"], "table": [], "vocaset": ["vocaset"]}
    voca = _grid(VOCA_NAMES)
    assert _counts(make_splits(FACEXHUBERT, voca)) == {"train": 12 * 72, "val": 12 * 4, "test": 12 * 4}
    # the trainers' layout holds BIWI's data or VOCASET's: there BIWI's presets leave VOCASET's subjects alone
    both = _grid(["F2", *VOCA_NAMES])
    layout = splits_for(both, corpora()["faceformer"].split_presets)
    assert {p: _counts(s) for p, s in layout.items()} == {
        "faceXhubert": {"train": 72, "val": 4, "test": 4},
        "codetalker": {"train": 32, "val": 4, "test-A": 4, "test-B": 0},
        "vocaset": {"train": 8 * 40, "val": 2 * 20, "test": 2 * 20}}
    assert list(splits_for(voca, corpora()["faceformer"].split_presets)) == ["vocaset"]


def test_a_corpus_with_its_own_protocol_needs_no_edit_of_splits(tiny_corpus, tmp_path, monkeypatch, capsys):
    registry.corpora()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # restored afterwards

    @register
    class HeldOut(BIWI):  # BIWI's files, one subject held out
        name = "heldout"
        split_presets = (SplitPreset("by-subject", ("train", "test"), lambda s, n: "test" if s == "M4" else "train"),
                         FACEXHUBERT)

    out = str(tmp_path / "ds")
    assert main(["prepare", "--from", "heldout", *corpus_archives(tiny_corpus), "-o", out, "--quiet"]) == 0
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["default_split"] == "by-subject" and list(m["splits"]) == ["by-subject", "faceXhubert"]
    assert m["splits"]["by-subject"]["test"] == ["M4_01", "M4_02", "M4_39", "M4_41", "M4_42", "M4_43", "M4_79"]
    assert len(m["splits"]["by-subject"]["train"]) == 12  # F1's 7, F3's 5 (e02, e03 are BIWI's gaps)
    capsys.readouterr()
    assert main(["validate", out]) == 0, capsys.readouterr()


def test_a_corpus_naming_presets_by_string_is_refused_in_one_line(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    with pytest.raises(ValueError) as e:
        register(type("Named", (BIWI,), {"name": "named", "split_presets": ("faceXhubert",)}))
    assert str(e.value) == ("corpus 'named': split_presets ('faceXhubert',) is not a tuple of "
                            "fxh_data.prepare.splits.SplitPreset")
