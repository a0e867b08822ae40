"""Every command and method that takes a prepared dataset, on a dataset of weights and on one of
FLAME parameters: each works on the channels (validate, inspect, the torch and Hugging Face
readers, Sample.motion) or refuses in one line naming the dataset, what it holds and the decode
command that makes vertices of it, exit status 2, writing nothing: never a traceback, never a
vertex output made of nothing. The datasets are built here: a table corpus of weights of a custom
set (kit.weights_table), and FLAME parameters derived from it (derive_dataset)."""

import json
import os

import numpy as np
import pytest
from kit import weights_table

from fxh_cli.data import main as data_main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.records import Derivation
from fxh_data.errors import DatasetError
from fxh_data.motion.representation import Representation
from fxh_data.prepare.derive import derive_dataset
from fxh_data.prepare.pipeline import PrepareOptions, prepare

NAMES = ("brow", "jaw", "lid", "smile")
SEQUENCES = {("S1", "a"): 12, ("S1", "b"): 9, ("S2", "c"): 10}
PARAMS = "parameters: FLAME 2020, exp 4, pose none (4 numbers), shape 3"
# each dataset: what it holds, the decode option that makes vertices of it
HOLDS = {"weights": ("weights: 4 channels of custom", "--rig RIG"), "params": (PARAMS, "--flame MODEL.pkl")}


def refusal(folder: str, dataset: str, what: str) -> str:
    """The one line a vertex-only ``what`` gives for the dataset ``dataset`` opened as ``folder``."""
    holds, option = HOLDS[dataset]
    return (f"{folder} holds {holds}; {what} needs vertices: decode it to vertices first: fxh-data decode {folder} "
            f"{option} -o OUT")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> str:
    """A folder holding ``weights`` (a table corpus' weights), ``params`` (FLAME parameters of the
    same samples, each subject's shape kept), ``corpus`` (the table) and ``pred.npy`` ((10, 4):
    a prediction of channels)."""
    base = tmp_path_factory.mktemp("motion_commands")
    rng = np.random.default_rng(5)
    sequences = {k: rng.uniform(0, 1, (t, len(NAMES))).astype(np.float32) for k, t in SEQUENCES.items()}
    prepare([weights_table(str(base / "corpus"), sequences, NAMES)], str(base / "weights"),
            PrepareOptions(corpus="table", progress=False))
    source = PreparedDataset(str(base / "weights"))
    shapes = {"S1": np.array([0.5, -1.0, 2.0]), "S2": np.array([1.0, 0.0, -0.25])}
    derivation = Derivation(operation="fit", source_manifest_sha256=source.manifest.manifest_sha256,
                            file="generic_model.pkl", sha256="1" * 64, options={})
    derive_dataset(source, str(base / "params"), Representation.flame("2020", 4, (), shape=3), lambda s: s.motion,
                   derivation, shapes=shapes.__getitem__)
    np.save(base / "pred.npy", np.zeros((10, len(NAMES)), np.float32))
    return str(base)


# (command line with {ds} for the dataset, what the refusal names as needing vertices): the
# commands' own refusals, and the reader's (PreparedDataset.faces / template()) where a writer asks it
REFUSED = [
    (["inspect", "{ds}", "--plot", "p.png"], "inspect --plot"),
    (["preview", "{ds}", "--key", "S1_S_a", "-o", "p.mp4"], "preview"),
    (["preview", "{ds}", "--npy", "pred.npy", "--subject", "S1", "-o", "p.mp4"], "preview"),
    (["export", "{ds}", "-o", "faceformer"], "export --format faceformer"),
    (["export", "{ds}", "-o", "faceformer", "--for", "codetalker"], "export --format faceformer"),
    (["export", "{ds}", "-o", "faceformer", "--naming", "vocaset"], "export --format faceformer"),
    (["export", "{ds}", "--format", "obj", "--key", "S1_S_a", "-o", "obj"], "export --format obj"),
    (["export", "{ds}", "--format", "ply", "--key", "S1_S_a", "-o", "ply"], "export --format ply"),
    (["export", "{ds}", "--format", "exr", "--key", "S1_S_a", "-o", "x.exr"], "export --format exr"),
    (["export", "{ds}", "--format", "exr", "--npy", "pred.npy", "-o", "x.exr"], "export --format exr"),
    # before: pc2/mdd wrote the (T, C) frames as if (T, V, 3), a traceback in exports/animation.py's pc2_bytes
    (["export", "{ds}", "--format", "pc2", "--key", "S1_S_a", "-o", "x.pc2"], "export --format pc2"),
    (["export", "{ds}", "--format", "mdd", "--key", "S1_S_a", "-o", "x.mdd"], "export --format mdd"),
]


@pytest.mark.parametrize("dataset", ["weights", "params"])
@pytest.mark.parametrize(("args", "what"), REFUSED, ids=[" ".join(a[:1] + a[2:]) for a, _ in REFUSED])
def test_a_vertex_only_command_refuses_channels_in_one_line_and_writes_nothing(root, dataset, args, what, capsys,
                                                                              monkeypatch):
    monkeypatch.chdir(root)
    before = set(os.listdir(root))
    assert data_main([a.format(ds=dataset) for a in args]) == 2
    assert capsys.readouterr().err.splitlines() == [f"fxh-data {args[0]}: error: {refusal(dataset, dataset, what)}"]
    assert set(os.listdir(root)) == before


# (command line, the one line on stderr) per dataset: the commands (and export formats) a channel
# dataset is the wrong kind for, which name the kind and what they want; exit status 2
WRONG_KIND = {
    "weights": [
        (["decode", "weights", "--flame", "model.pkl", "-o", "out"],
         "fxh-data decode: error: weights holds weights (weights: 4 channels of custom): decode them with --rig"),
        (["fit", "weights", "--rig", "rig.npz", "-o", "out"],
         "fxh-data fit: error: weights holds weights: 4 channels of custom; fit turns vertices into weights"),
        (["export", "weights", "--format", "usd", "--key", "S1_S_a", "-o", "out"],
         "fxh-data export: error: weights: weights: 4 channels of custom; give --rig RIG, the blend shapes they drive"),
        (["export", "weights", "--format", "glb", "--key", "S1_S_a", "-o", "out"],
         "fxh-data export: error: weights: weights: 4 channels of custom; give --rig RIG, the blend shapes they drive"),
        (["export", "weights", "--format", "livelink", "--key", "S1_S_a", "-o", "out"],
         "fxh-data export: error: weights sample S1_S_a: channel 'brow' is not in the arkit52 set")],
    "params": [
        (["decode", "params", "--rig", "rig.npz", "-o", "out"],
         f"fxh-data decode: error: params holds FLAME parameters ({PARAMS}): decode them with --flame"),
        (["fit", "params", "--rig", "rig.npz", "-o", "out"],
         f"fxh-data fit: error: params holds {PARAMS}; fit turns vertices into weights"),
        (["export", "params", "--format", "usd", "--key", "S1_S_a", "-o", "out"],
         f"fxh-data export: error: {refusal('params', 'params', 'PreparedDataset.template()')}"),
        (["export", "params", "--format", "glb", "--key", "S1_S_a", "-o", "out"],
         f"fxh-data export: error: {refusal('params', 'params', 'PreparedDataset.template()')}"),
        (["export", "params", "--format", "livelink", "--key", "S1_S_a", "-o", "out"],
         f"fxh-data export: error: params: livelink writes ARKit-52 weights, and this dataset's motion is {PARAMS} "
         "(fxh-data fit makes a weights dataset of it with a rig)")],
}


@pytest.mark.parametrize(("args", "line"), [c for cases in WRONG_KIND.values() for c in cases],
                         ids=[" ".join(c[0][:4]) for cases in WRONG_KIND.values() for c in cases])
def test_a_command_for_another_kind_names_the_kind_a_channel_dataset_is(root, args, line, capsys, monkeypatch):
    monkeypatch.chdir(root)
    assert data_main(args) == 2
    assert capsys.readouterr().err.splitlines() == [line]
    assert not os.path.exists(os.path.join(root, "out"))


@pytest.mark.parametrize("dataset", ["weights", "params"])
def test_validate_and_inspect_work_on_channels_without_a_vertex_space(root, dataset, capsys, monkeypatch):
    monkeypatch.chdir(root)
    assert data_main(["validate", dataset, "--quiet"]) == 0
    assert capsys.readouterr().out.startswith(f"OK {dataset}: 3 samples in 1 shard(s)")
    assert data_main(["inspect", dataset]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == f"motion: {HOLDS[dataset][0]}"
    assert not any(line.startswith("space:") for line in lines)  # weights have no units, no axes
    assert lines[3:7] == ["", "subject    samples   frames   seconds", "S1               2       21       0.8",
                          "S2               1       10       0.4"]
    assert data_main(["inspect", dataset, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["units"], s["axes"], s["vertices"]) == (None, None, 0)


@pytest.mark.parametrize("dataset", ["weights", "params"])
def test_the_readers_vertex_methods_refuse_channels_in_one_line(root, dataset):
    folder = os.path.join(root, dataset)
    ds = PreparedDataset(folder)
    s = ds["S1_S_a"]
    assert s.vertices is None and s.motion.shape == (12, 4) and s.motion.dtype == np.float32
    np.testing.assert_array_equal(s.template, np.zeros(4, np.float32))  # a channel dataset's "template"
    for what, call in [("PreparedDataset.faces", lambda: ds.faces),
                       ("PreparedDataset.template()", lambda: ds.template("S1")),
                       ("PreparedDataset.template()", lambda: ds.template("S1", raw=True)),
                       ("PreparedDataset.stats()", lambda: ds.stats("S1")),
                       ("PreparedDataset.to_raw()", lambda: ds.to_raw("S1", s.motion))]:
        with pytest.raises(DatasetError) as exc:
            call()
        assert str(exc.value) == refusal(folder, dataset, what)
    assert ds.regions is None
    with pytest.raises(DatasetError, match=r"^no subject 'S9' in .* \(subjects: S1, S2\)$"):
        ds.shape("S9")
    expected = None if dataset == "weights" else np.array([0.5, -1.0, 2.0], np.float32)
    np.testing.assert_array_equal(ds.shape("S1"), expected)
    with pytest.raises(DatasetError, match=r"^no split 'train' in .*: its corpus assigned no splits \(every sample "
                                           r"is in keys\(\)\)$"):
        ds.split("train")


@pytest.mark.parametrize(("option", "named"), [(["--vertices", "v.json"], "--vertices applies"),
                                               (["--regions", "reg"], "--regions applies"),
                                               (["--float16", "--recipe", "codetalker"], "--float16, --recipe apply"),
                                               (["--units", "m", "--up", "+y"], "--units, --up apply")])
def test_prepare_refuses_the_vertex_only_options_for_a_corpus_of_weights(root, option, named, capsys, monkeypatch,
                                                                         tmp_path):
    monkeypatch.chdir(root)
    (tmp_path / "v.json").write_text("[0, 1, 2]")
    os.makedirs(tmp_path / "reg")
    (tmp_path / "reg" / "lve.txt").write_text("0, 1")
    (tmp_path / "reg" / "fdd.txt").write_text("2")
    option = [str(tmp_path / o) if o in ("v.json", "reg") else o for o in option]
    out = str(tmp_path / "out")
    assert data_main(["prepare", "--from", "table", "corpus/LIST.csv", "-o", out, "--quiet", *option]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"fxh-data prepare: error: LIST.csv:2: motion S1_a.npy: holds weights: 4 channels of custom, and {named} to "
        "vertices only: prepare it without"]
    assert not os.path.exists(os.path.join(out, "manifest.json"))


def test_prepare_of_weights_takes_recipe_none(root, tmp_path, monkeypatch):
    monkeypatch.chdir(root)
    out = str(tmp_path / "out")
    assert data_main(["prepare", "--from", "table", "corpus/LIST.csv", "-o", out, "--quiet", "--recipe", "none"]) == 0
    assert PreparedDataset(out).manifest.motion == PreparedDataset("weights").manifest.motion

