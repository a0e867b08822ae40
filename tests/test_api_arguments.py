"""The Python API refuses what the commands refuse, in one line: ``PrepareOptions`` with the
rules of ``fxh-data prepare``'s options, ``prepare``'s sources, a reader's index and folder,
``TorchDataset``'s index and ``BucketBatches``' arguments."""

import os
import pathlib

import numpy as np
import pytest

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import DatasetError
from fxh_data.prepare.pipeline import PrepareOptions, prepare

CORPORA = "artalk, biwi, faceformer, livelink, meshseq, table, vocaset"


@pytest.mark.parametrize("options, message", [
    ({"jobs": -3}, "PrepareOptions.jobs: -3 must be an integer from 1 to 256"),
    ({"jobs": True}, "PrepareOptions.jobs: True must be an integer from 1 to 256"),
    ({"jobs": "2"}, "PrepareOptions.jobs: '2' must be an integer from 1 to 256"),
    ({"fps": 0}, "PrepareOptions.fps: 0 must be an integer from 1 to 1000"),
    ({"source_fps": 2.5}, "PrepareOptions.source_fps: 2.5 must be an integer from 1 to 1000"),
    ({"shard_bytes": -1}, "PrepareOptions.shard_bytes: -1 must be an integer from 1 to 1000000000000"),
    ({"tolerance_s": float("nan")}, "PrepareOptions.tolerance_s: nan must be a number from 0 to 3600"),
    ({"tolerance_s": -0.1}, "PrepareOptions.tolerance_s: -0.1 must be a number from 0 to 3600"),
    ({"vertex_dtype": "int8"}, "PrepareOptions.vertex_dtype: unknown vertex encoding 'int8'; choose one of float32, "
                               "float16"),
    ({"recipe": "nope"}, "PrepareOptions.recipe: unknown recipe 'nope'; choose one of faceXhubert, isotropic, "
                         "codetalker, none"),
    ({"corpus": "nope"}, f"PrepareOptions.corpus: unknown corpus 'nope'; choose one of {CORPORA}"),
    ({"progress": "no"}, "PrepareOptions.progress: 'no' must be True or False"),
    ({"force": 1}, "PrepareOptions.force: 1 must be True or False"),
])
def test_prepare_options_refuse_what_the_command_refuses(options, message):
    with pytest.raises(ValueError) as err:
        PrepareOptions(**options)
    assert str(err.value) == message


@pytest.mark.parametrize("option, field, value", [
    ("--fps", "fps", 0), ("--source-fps", "source_fps", 1001), ("-j", "jobs", 257),
    ("--tolerance", "tolerance_s", 3601),
])
def test_the_command_and_the_options_say_the_same_rule(capsys, tmp_path, option, field, value):
    with pytest.raises(ValueError) as err:
        PrepareOptions(**{field: value})
    rule = str(err.value).split(f"{value} ", 1)[1]
    with pytest.raises(SystemExit) as exit_:
        main(["prepare", str(tmp_path), "-o", str(tmp_path / "out"), option, str(value)])
    assert exit_.value.code == 2
    assert f": '{value}' {rule} (see fxh-data prepare --help)" in capsys.readouterr().err


def test_options_made_right_are_kept():
    opts = PrepareOptions(fps=np.int64(25), jobs=np.int32(2), tolerance_s=1)
    assert (opts.fps, opts.jobs, opts.tolerance_s) == (25, 2, 1.0)
    assert (type(opts.fps), type(opts.jobs), type(opts.tolerance_s)) == (int, int, float)  # the request is JSON


def test_one_source_is_a_path_not_its_letters(tiny_corpus, tmp_path):
    out = tmp_path / "ds"
    made = prepare(tiny_corpus, str(out), PrepareOptions(progress=False))
    assert made.manifest.counts.written == 19 and not made.up_to_date
    # the same command, spelt as a Path, a generator of one, a tuple: up to date (not 0 sequences)
    for sources in (pathlib.Path(tiny_corpus), (s for s in [tiny_corpus]), (tiny_corpus,)):
        again = prepare(sources, out, PrepareOptions(progress=False))
        assert again.up_to_date and again.manifest.counts.written == 19


@pytest.mark.parametrize("sources, out, opts, message", [
    ([], "o", PrepareOptions(), "sources: none given; name the corpus' archives and/or folders"),
    ([123], "o", PrepareOptions(), "sources: 123 is not a path (str or os.PathLike)"),
    (b"corpus", "o", PrepareOptions(), "sources: bytes is not a path (str or os.PathLike) or a list of paths"),
    (7, "o", PrepareOptions(), "sources: int is not a path (str or os.PathLike) or a list of paths"),
    (["c"], 123, PrepareOptions(), "out: int is not a path (str or os.PathLike)"),
    (["c"], "o", None, "opts: NoneType is not a PrepareOptions"),
])
def test_prepare_refuses_arguments_of_the_wrong_kind(tmp_path, monkeypatch, sources, out, opts, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError) as err:
        prepare(sources, out, opts)
    assert str(err.value) == message
    assert os.listdir(tmp_path) == []  # nothing made


def test_a_reader_refuses_an_index_or_folder_of_the_wrong_kind(prepared, tiny_corpus):
    ds = PreparedDataset(prepared)
    for key, kind in ((True, "bool"), (1.0, "float"), (None, "NoneType"), (b"F1_01", "bytes"), (slice(0, 2), "slice"),
                      (np.bool_(True), "bool")):
        with pytest.raises(DatasetError) as err:
            ds[key]
        assert str(err.value) == f"{prepared}: a sample is looked up by its key (str) or its position (int), not {kind}"
    with pytest.raises(IndexError, match=f"^sample 19 of {prepared}, which holds 19$"):
        ds[19]
    assert ds[-1].key == ds.keys()[-1] and ds[np.int64(1)].key == ds.keys()[1]
    for call in (lambda: ds.template("F9"), lambda: ds.stats("F9"), lambda: ds.to_raw("F9", np.zeros((2, 3)))):
        with pytest.raises(DatasetError) as err:
            call()
        assert str(err.value) == f"no subject 'F9' in {prepared} (subjects: F1, F3, M4)"
    for folder, kind in ((123, "int"), (None, "NoneType"), (b"ds", "bytes")):
        with pytest.raises(DatasetError) as err:
            PreparedDataset(folder)
        assert str(err.value) == f"PreparedDataset: a dataset is a folder (str or os.PathLike) or a URL, not {kind}"
    archive = os.path.join(tiny_corpus, "rest.tgz")
    with pytest.raises(DatasetError) as err:
        PreparedDataset(archive)
    assert str(err.value) == f"{archive}: not a folder; a dataset is the folder fxh-data prepare wrote"
    assert PreparedDataset(pathlib.Path(prepared)).keys() == ds.keys()


def test_torch_dataset_and_batches_refuse_arguments_of_the_wrong_kind(prepared):
    pytest.importorskip("torch")
    from fxh_data.dataset.torch_dataset import BucketBatches, TorchDataset

    td = TorchDataset(pathlib.Path(prepared), split="train")
    for i, kind in ((True, "bool"), (1.5, "float"), ("F1_01", "str")):
        with pytest.raises(DatasetError) as err:
            td[i]
        assert str(err.value) == f"{prepared}: a TorchDataset item is looked up by its position (int), not {kind}"
    with pytest.raises(IndexError, match=f"^item {len(td)} of a TorchDataset of {len(td)} samples of {prepared}$"):
        td[len(td)]
    for args, message in (
            (([1, 2], 0, 0), "batch_size 0 must be an integer ≥ 1"),
            (([1, 2], 1, 0, 0, 0), "world 0 must be an integer ≥ 1"),
            (([1, 2], 1, 0, 2, 2), "rank 2 must be an integer from 0 to 1 (world 2)"),
            (([1, 2], 1, 0, -1, 2), "rank -1 must be an integer from 0 to 1 (world 2)"),
            (([1, 2], 1, 1.5), "seed 1.5 must be an integer"),
            (([1, -2], 1, 0), "lengths must be a list of integers ≥ 0 (TorchDataset.frames())"),
            ((None, 1, 0), "lengths must be a list of integers ≥ 0 (TorchDataset.frames())"),
            (([1, 2], 1, 2**60), "seed 1152921504606846976 and epoch 0 make a generator seed out of torch's range; "
                                 "choose a seed from -92230953439944 to 184461906879888")):
        with pytest.raises(ValueError) as err:
            BucketBatches(*args)
        assert str(err.value) == f"BucketBatches: {message}"
    batches = BucketBatches([3, 1, 2], 1, seed=-1)
    with pytest.raises(ValueError, match="^BucketBatches: epoch -1 must be an integer ≥ 0$"):
        batches.set_epoch(-1)
    assert sorted(i for b in batches for i in b) == [0, 1, 2]
