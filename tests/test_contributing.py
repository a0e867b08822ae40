"""docs/CONTRIBUTING.md's recipes, each followed literally: what a contributor writes, in the places
the recipe names, and the commands that must then take it with no other change."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest
from kit import frames_around, noise_audio, ply_ascii, small_face, tar_bytes, wav_bytes

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.exports import formats
from fxh_data.exports.formats import FILE, ExportFormat, OneSequence
from fxh_data.io.atomic import write_bytes

# "Adding a corpus", as written: one module of the contributor's own package, a subclass of Corpus
# decorated with @register declaring name, layout, space, source_fps and default_fps, implementing
# classify (Entry | Unknown | None) and, having frame files, frame_number and decode_frame.
MY_CORPUS = '''\
"""My lab's scans: scans/<S>/<seq>.tar of fNNN.xyz frames (V little-endian float32 xyz triples,
centimetres), voice/<S>_<seq>.wav, neutral/<S>.ply."""

import re

import numpy as np

from fxh_data.corpora import AUDIO, SEQUENCE, TEMPLATE, Corpus, CorpusSpace, Entry, Unknown, register
from fxh_data.corpora import valid_sequence_name
from fxh_data.errors import InputError

_SEQUENCE = re.compile(r"(?:^|/)scans/([A-Za-z0-9]+)/([^/]+)\\.tar$")
_AUDIO = re.compile(r"(?:^|/)voice/([A-Za-z0-9]+)_([^/_]+)\\.wav$")
_TEMPLATE = re.compile(r"(?:^|/)neutral/([A-Za-z0-9]+)\\.ply$")
_FRAME = re.compile(r"(?:^|/)f(\\d{1,9})\\.xyz$")


@register
class MyCorpus(Corpus):
    name = "mycorpus"
    layout = "my lab's scans (scans/<S>/<seq>.tar of fNNN.xyz, voice/<S>_<seq>.wav, neutral/<S>.ply)"
    space = CorpusSpace("cm", 0.01, up="Y", front="Z")
    source_fps = 50
    default_fps = 25

    def classify(self, path):
        for pattern, kind in ((_SEQUENCE, SEQUENCE), (_AUDIO, AUDIO)):
            if m := pattern.search(path):
                if not valid_sequence_name(m[2]):
                    return Unknown(f"sequence {m[2]!r} is not 01-40 or e01-e40")
                return Entry(kind, m[1], m[2])
        if m := _TEMPLATE.search(path):
            return Entry(TEMPLATE, m[1])
        return None

    def frame_number(self, member):
        m = _FRAME.search(member)
        return int(m[1]) if m else None

    def decode_frame(self, data, source):
        if not data or len(data) % 12:
            raise InputError(source, f"{len(data)} bytes is no whole number of xyz float32 triples", "unreadable")
        return np.frombuffer(data, "<f4").reshape(-1, 3).astype(np.float32)
'''


def test_the_corpus_recipe(tmp_path):
    """"Adding a corpus": the module above in a package of one's own, registered through the entry
    point group ``fxh.corpora`` as the recipe's TOML does (the dist-info pip leaves), then the real
    ``fxh-data prepare --from mycorpus`` and ``fxh-data validate``: the corpus is offered, its frames
    decoded and halved to 25 fps, its names and unused files accounted for, its units recorded."""
    site = tmp_path / "site"
    (site / "my_package").mkdir(parents=True)
    (site / "my_package" / "__init__.py").write_text("")
    (site / "my_package" / "my_corpus.py").write_text(MY_CORPUS)
    info = site / "my_package-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-package\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent("""\
        [fxh.corpora]
        mycorpus = my_package.my_corpus:MyCorpus
        """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}

    template, faces = small_face(seed=3, n=24)
    src = tmp_path / "lab"
    (src / "neutral").mkdir(parents=True)
    (src / "neutral" / "S1.ply").write_bytes(ply_ascii(template, faces))
    scans = {}
    for i, seq in enumerate(["01", "e02"]):
        scans[seq] = frames_around(template, 20 + 2 * i, seed=i)  # at 50 fps: 0.4 s and 0.44 s
        (src / "scans" / "S1").mkdir(parents=True, exist_ok=True)
        (src / "scans" / "S1" / f"{seq}.tar").write_bytes(tar_bytes(
            {f"{seq}/f{n + 1:03d}.xyz": frame.astype("<f4").tobytes() for n, frame in enumerate(scans[seq])}))
        (src / "voice").mkdir(exist_ok=True)
        audio = noise_audio(len(scans[seq]) / 50, 16000, seed=i)
        (src / "voice" / f"S1_{seq}.wav").write_bytes(wav_bytes(audio, 16000))
    (src / "scans" / "S1" / "99.tar").write_bytes(b"")  # a name the corpus refuses
    (src / "README.txt").write_text("not part of the corpus")

    shown = subprocess.run(["fxh-data", "prepare", "--help"], env=env, capture_output=True, text=True, check=True)
    assert "mycorpus: my lab's scans (scans/<S>/<seq>.tar of fNNN.xyz, voice/<S>_<seq>.wav, neutral/<S>.ply)" in \
        " ".join(shown.stdout.split())
    out = tmp_path / "ds"
    done = subprocess.run(["fxh-data", "prepare", "--from", "mycorpus", str(src), "-o", str(out), "--json", "-j", "1"],
                          env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["counts"]["written"] == 2
    checked = subprocess.run(["fxh-data", "validate", str(out), "--quiet"], env=env, capture_output=True, text=True)
    assert checked.returncode == 0, checked.stdout + checked.stderr

    ds = PreparedDataset(str(out))
    m = ds.manifest
    assert (m.corpus, m.fps, m.source_fps) == ("mycorpus", 25, 50)
    assert m.space == {"units": "cm", "metres": 0.01, "up": "Y", "front": "Z"}  # what exports and point caches use
    assert ds.keys() == ["S1_01", "S1_42"]  # BIWI-style names: e02 is sentence 42
    assert [(r.source, r.reason) for r in m.rejected] == [("lab/scans/S1/99.tar", "unknown_name")]
    assert m.ignored[0].examples == ("lab/README.txt",)
    t64 = template.astype(np.float32).astype(np.float64)  # the PLY's float properties
    for key, seq in (("S1_01", "01"), ("S1_42", "e02")):
        kept = scans[seq][::2].astype(np.float64)  # every 50/25-th frame
        want = ((kept - t64.mean(0)) / (t64.max(0) - t64.min(0))).astype(np.float32)
        np.testing.assert_allclose(np.asarray(ds[key].vertices), want, rtol=0, atol=1e-6)
    raw = ds.to_raw("S1", np.asarray(ds["S1_01"].vertices), ds["S1_01"].framestats)
    np.testing.assert_allclose(raw, scans["01"][::2], rtol=0, atol=1e-3)
    assert sys.modules.get("my_package") is None  # the plugin ran in the commands, not in this process


def test_the_export_format_recipe(prepared, tmp_path, monkeypatch, capsys):
    """Adding an export format: the CSV of each frame's centroid, as the recipe writes it, is
    one entry of EXPORTS and its writer; fxh-data export then offers it, writes it and says so."""
    def help_text() -> str:
        with pytest.raises(SystemExit) as exit_:
            main(["export", "--help"])
        assert exit_.value.code == 0
        return capsys.readouterr().out

    def choices(text: str) -> list[str]:
        return re.search(r"--format \{([^}]*)\}", text)[1].split(",")

    assert choices(help_text()) == list(formats.EXPORTS) == ["faceformer", "pc2", "mdd", "obj", "ply", "exr", "usd",
                                                             "glb", "livelink"]

    # The recipe's code, as it stands there.
    @dataclass(frozen=True)
    class CentroidsWritten:
        format: str
        table: str
        frames: int

    def write_centroids(seq: OneSequence, path: str) -> CentroidsWritten:
        rows = "".join(f"{t},{x!r},{y!r},{z!r}\n" for t, (x, y, z) in enumerate(seq.frames.mean(axis=1).tolist()))
        write_bytes(path, ("frame,x,y,z\n" + rows).encode())
        return CentroidsWritten("csv", path, len(seq.frames))

    entry = ExportFormat("csv", "frame centroids", FILE, (), write_centroids,
                         lambda w: f"wrote {w.frames} frame centroids to {w.table}")
    monkeypatch.setitem(formats.EXPORTS, "csv", entry)  # the recipe's EXPORTS["csv"] = …, undone afterwards

    text = " ".join(help_text().split())  # unwrapped
    assert choices(text) == list(formats.EXPORTS) == ["faceformer", "pc2", "mdd", "obj", "ply", "exr", "usd", "glb",
                                                      "livelink", "csv"]
    assert "livelink Live Link Face CSV of ARKit-52 weights, csv frame centroids" in text
    assert "pc2, mdd, exr, usd, glb, livelink, csv: the file to write (.pc2, .mdd, .exr, .usd, .glb or .csv appended" in text
    assert "pc2/mdd/exr/usd/glb/livelink/csv: replace existing output files" in text

    ds = PreparedDataset(prepared)
    s = ds["F1_41"]
    raw = ds.to_raw(s.subject, s.vertices, s.framestats)  # the frames the writer is handed: raw units
    out = tmp_path / "centroids"
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out)]) == 0
    assert capsys.readouterr().out == f"wrote {len(raw)} frame centroids to {out}.csv\n"
    with open(f"{out}.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["frame", "x", "y", "z"] and len(rows) == len(raw) + 1
    assert np.array_equal(np.array(rows[1:], float), np.column_stack([np.arange(len(raw)), raw.mean(axis=1)]))

    # the table's promise for a FILE format: an existing file is refused without --force, kept as it was
    before = (tmp_path / "centroids.csv").read_bytes()
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out)]) == 2
    assert capsys.readouterr().err == (f"fxh-data export: error: {out}.csv: exists; fxh does not overwrite files "
                                       "unless --force\n")
    assert (tmp_path / "centroids.csv").read_bytes() == before
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out), "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"format": "csv", "table": f"{out}.csv", "frames": len(raw)}


def test_a_model_option_added_as_contributing_says_reaches_help_the_run_config_and_training(prepared, tmp_path):
    """"Adding a model variant", anything else: a ``ModelConfig`` field used in ``FaceXHuBERT``, a
    ``TrainOptions`` field of the same name and its ``fxh-train`` option, and nothing more
    (``MODEL_OPTION_STEPS``, applied to a copy of the code): the option is in ``--help``, in the
    run's config (model and training), in the trained weights, and a resumed run keeps it."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from model_kit import MODEL_OPTION_STEPS, TINY_ARGS, with_model_option

    from fxh_model.checkpoint import load_checkpoint

    with open(os.path.join(os.path.dirname(__file__), "..", "docs", "CONTRIBUTING.md"), encoding="utf-8") as f:
        recipe = f.read()
    for path, _, _ in MODEL_OPTION_STEPS:  # the steps touch the files the recipe names, and no other
        assert f"`{path.replace('fxh_model/', 'model/').replace('fxh_cli/', 'cli/')}`" in recipe, path
    root = with_model_option(str(tmp_path / "code"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
           "HF_HUB_OFFLINE": "1"}

    def fxh_train(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", "import sys; from fxh_cli.train import main; sys.exit(main())",
                               *args], env=env, capture_output=True, text=True, timeout=600)

    shown = fxh_train("--help")
    assert shown.returncode == 0 and re.search(r"\n  --emotion-bias +a bias on the emotion projection\n", shown.stdout)
    run = str(tmp_path / "run")
    trained = fxh_train(prepared, "-o", run, "--epochs", "1", "--emotion-bias", *TINY_ARGS)
    assert trained.returncode == 0, trained.stderr
    with open(os.path.join(run, "config.json")) as f:
        config = json.load(f)
    assert config["model"]["emotion_bias"] is True and config["train"]["emotion_bias"] is True
    weights, _, _ = load_checkpoint(run)
    assert weights["emo_vector.bias"].shape == (config["model"]["gru_hidden"],)
    refused = fxh_train(prepared, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS)
    assert refused.returncode == 2 and refused.stderr.strip().endswith(
        f"{run} was started with --emotion-bias True (not False): resume with the same options (only --epochs, "
        "--workers, --device, --save-every, --compile may change)"), refused.stderr
