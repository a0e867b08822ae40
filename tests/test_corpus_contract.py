"""The corpus contract: a corpus is one file, registered in the registry or through the entry
point group ``fxh.corpora``, and prepare, validate and the reader take it with no other change."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from kit import frames_around, noise_audio, ply_ascii, small_face, wav_bytes

import fxh_data.corpora as registry
from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset

# A corpus that no fxh module knows: one flat folder of <S>-<seq>.npy (T, V, 3), <S>-<seq>.wav
# and <S>.ply. This text is the whole of it.
CORPUS_MODULE = '''
import re

from fxh_data.corpora import ARRAY, AUDIO, TEMPLATE, Corpus, Entry, Unknown, register, valid_sequence_name
from fxh_data.prepare.splits import FACEXHUBERT

_SEQUENCE = re.compile(r"(?:^|/)([A-Za-z0-9]+)-([^/-]+)\\.(npy|wav)$")
_TEMPLATE = re.compile(r"(?:^|/)([A-Za-z0-9]+)\\.ply$")


{decorator}
class FlatFolder(Corpus):
    name = "{name}"
    layout = "one folder of <S>-<seq>.npy (T, V, 3), <S>-<seq>.wav and <S>.ply"
    split_presets = (FACEXHUBERT,)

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
    m = ds.manifest.to_json()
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


# Broken plugins, each its own distribution: (distribution, version, entry point, module name, module text)
BROKEN_PLUGINS = [
    ("fxh-raises", "1.0", "raises = raises_plugin:Nope", "raises_plugin",
     'raise RuntimeError("plugin bug\\nsecond line")'),
    ("fxh-biwi-again", "2.0", "biwi2 = biwi_again:Again", "biwi_again",
     CORPUS_MODULE.format(decorator="@register", name="biwi").replace("FlatFolder", "Again")),
    ("fxh-ghost", "0.1", "ghost = no_such_module:Ghost", None, None),
    ("fxh-bad-name", "3.0", "badname = bad_name:BadName", "bad_name",
     CORPUS_MODULE.format(decorator="", name="Bad Name").replace("FlatFolder", "BadName")),
    ("fxh-exits", "1.0", "exits = exits_plugin", "exits_plugin", "import sys\nsys.exit(3)"),
    ("fxh-half", "1.0", "half = half_plugin", "half_plugin",  # the first of its corpora registers, the second fails
     CORPUS_MODULE.format(decorator="@register", name="halfgood")
     + CORPUS_MODULE.format(decorator="@register", name="halfgood").replace("FlatFolder", "Other")),
    ("fxh-no-layout", "1.0", "nolayout = no_layout:NoLayout", "no_layout",
     "from fxh_data.corpora import Corpus\nclass NoLayout(Corpus):\n    name = 'nolayout'\n"),
    ("fxh-function", "1.0", "function = function_plugin:make", "function_plugin", "def make():\n    pass\n"),
]
LEFT_OUT = sorted([
    "fxh: corpus plugin raises from distribution fxh-raises (1.0) left out: RuntimeError: plugin bug\\x0asecond line",
    "fxh: corpus plugin biwi2 from distribution fxh-biwi-again (2.0) left out: ValueError: corpus name 'biwi' is taken "
    "by fxh_data.corpora.biwi",
    "fxh: corpus plugin ghost from distribution fxh-ghost (0.1) left out: ModuleNotFoundError: No module named "
    "'no_such_module'",
    "fxh: corpus plugin badname from distribution fxh-bad-name (3.0) left out: ValueError: corpus BadName: name "
    "'Bad Name' is not a lower-case word",
    "fxh: corpus plugin exits from distribution fxh-exits (1.0) left out: SystemExit: 3",
    "fxh: corpus plugin half from distribution fxh-half (1.0) left out: ValueError: corpus name 'halfgood' is taken "
    "by half_plugin",
    "fxh: corpus plugin nolayout from distribution fxh-no-layout (1.0) left out: ValueError: corpus 'nolayout': no "
    "layout (one line saying what the corpus looks like on disk)",
    "fxh: corpus plugin function from distribution fxh-function (1.0) left out: ValueError: function_plugin:make is "
    "function, neither a Corpus subclass nor a module",
])


def _distribution(site, name: str, version: str, entry_point: str, module: str | None, text: str | None) -> None:
    """An installed distribution, as pip leaves one: ``NAME-VERSION.dist-info`` and its module."""
    info = site / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[fxh.corpora]\n{entry_point}\n")
    if module:
        (site / f"{module}.py").write_text(text)


def _plugin_site(tmp_path):
    site = tmp_path / "site"
    for plugin in BROKEN_PLUGINS:
        _distribution(site, *plugin)
    _distribution(site, "fxh-flat", "1.0", "flatplugin = flat_plugin:FlatFolder", "flat_plugin",
                  CORPUS_MODULE.format(decorator="", name="flatplugin"))
    return site


@pytest.mark.parametrize("command", [["--help"], ["prepare", "--from", "biwi", "--help"], ["validate", "--help"]])
def test_broken_plugins_are_left_out_in_one_line_each(tmp_path, command):
    site = _plugin_site(tmp_path)
    r = subprocess.run([os.path.join(os.path.dirname(sys.executable), "fxh-data"), *command], capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(site)}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert sorted(r.stderr.splitlines()) == LEFT_OUT  # once each, no traceback
    if command[0] == "prepare":  # the working plugin is still a corpus of --from
        assert "flatplugin: one folder of <S>-<seq>.npy" in " ".join(r.stdout.split())
        assert "halfgood" not in r.stdout  # what the failing plugin registered before it failed is taken back


def test_the_registry_is_the_same_every_call_broken_plugins_left_out(tmp_path, clean_registry, capsys):
    built_in = set(registry.corpora())
    clean_registry.syspath_prepend(str(_plugin_site(tmp_path)))
    clean_registry.setattr(registry, "_loaded", False)  # the next lookup reads the entry points
    first = registry.corpora()
    assert sorted(capsys.readouterr().err.splitlines()) == LEFT_OUT
    assert set(first) == built_in | {"flatplugin"} and registry.corpora() == first
    assert capsys.readouterr().err == ""  # said once
    for module in ("flat_plugin", "biwi_again", "bad_name", "half_plugin", "no_layout", "function_plugin"):
        sys.modules.pop(module, None)
