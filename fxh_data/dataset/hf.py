"""Hugging Face ``datasets`` over the shards: the features to declare, and a loader.

``datasets``' webdataset builder decodes each ``.npy`` member with numpy and each ``.json`` member
with ``json.loads``. Left to infer the features, it turns every array into nested lists of Python
floats (a (T, V, 3) sample is 3·V·T objects) and converting a dataset takes minutes and gigabytes
(README, "Hugging Face datasets"). Declared up front, each array is a fixed-shape Arrow column with
a variable first dimension, written from the numpy buffer as it is:

>>> from datasets import load_dataset
>>> hf = load_dataset("webdataset", data_files="prepared/shard-*.tar", split="train",
...                   features=features("prepared"), writer_batch_size=10).with_format("numpy", dtype=None)
>>> hf[0]["vertices.npy"].shape, hf[0]["audio.npy"].dtype   # (T, V, 3) float32 normalised, float32 16 kHz

or ``load("prepared", split="train")`` for one of the dataset's own splits. Needs ``datasets``
(``pip install datasets``).
"""

from __future__ import annotations

import json
import os

import numpy as np

from fxh_data.dataset.manifest import load_manifest
from fxh_data.dataset.records import Member, SampleRecord
from fxh_data.dataset.shards import META
from fxh_data.errors import DatasetError

KEY_COLUMN, URL_COLUMN = "__key__", "__url__"  # what the webdataset builder adds to every sample
# the split ``load_dataset`` puts a plain list of data files in (not one of the dataset's own splits)
DATA_FILES_SPLIT = "train"
# Samples ``datasets`` holds in memory while it converts them (its default, 100, holds gigabytes of
# BIWI: 2.6 GiB peak for the demo dataset, 0.5 GiB with 10, as fast)
WRITER_BATCH_SAMPLES = 10


def _datasets():
    try:
        import datasets
    except ImportError as exc:
        raise ImportError(f"fxh_data.dataset.hf needs Hugging Face datasets, which cannot be imported ({exc}): "
                          "pip install datasets") from None
    return datasets


def _array_feature(datasets, folder: str, name: str, member: Member):
    """A ``.npy`` member's feature: the first dimension (frames or samples) varies from sample to
    sample, the others are the manifest's."""
    value, shape = np.dtype(member.dtype).name, member.shape  # '<f4' → 'float32'
    if len(shape) == 1:
        return datasets.List(datasets.Value(value))
    arrays = {2: datasets.Array2D, 3: datasets.Array3D}
    if len(shape) not in arrays:
        raise DatasetError(f"{folder}: member {name} has {len(shape)} dimensions; fxh writes 1 to 3")
    return arrays[len(shape)]((None, *shape[1:]), value)


def _metadata(folder: str, samples: tuple[SampleRecord, ...]) -> list[dict]:
    """Every sample's ``.json`` member, read at the manifest's offsets."""
    out = []
    for rec in samples:
        member = rec.members[META]
        path = os.path.join(folder, rec.shard)
        try:
            with open(path, "rb") as f:
                f.seek(member.offset)
                data = f.read(member.size)
            out.append(json.loads(data))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: {rec.key}.{META} unreadable ({exc}); "
                               f"fxh-data validate {folder} tells more") from None
    return out


def features(folder: str):
    """The ``datasets.Features`` of the dataset's shards, as the webdataset builder names the
    columns: one per member (``vertices.npy``: ``Array3D((None, V, 3), 'float32')``, normalised
    units, or ``offsets.npy`` float16 with ``--float16``; ``audio.npy``: ``List(float32)``, the whole
    16 kHz recording; ``framestats.npy``: ``Array2D((None, 4), 'float64')``, codetalker only;
    ``motion.npy`` instead of the vertices for weights or parameters: ``Array2D((None, C), 'float32')``;
    ``json``: the sample metadata as a struct, its types those of every sample's metadata), plus
    ``__key__`` and ``__url__`` (strings). Array shapes and dtypes come from the manifest."""
    datasets = _datasets()
    manifest = load_manifest(folder)
    samples = manifest.samples
    if not samples:
        raise DatasetError(f"{folder}: the dataset holds no samples")
    members = samples[0].members
    for rec in samples:
        if rec.members.keys() != members.keys():
            raise DatasetError(f"{folder}: sample {rec.key} has members {sorted(rec.members)}, "
                               f"{samples[0].key} has {sorted(members)}; one set of features needs the same")
    import pyarrow as pa

    columns = {}
    for name, member in sorted(members.items(), key=lambda item: item[1].offset):  # the shard's order
        if name == META:
            schema = pa.Table.from_pylist(_metadata(folder, samples)).schema
            columns[name] = dict(datasets.Features.from_arrow_schema(schema))
        else:
            columns[name] = _array_feature(datasets, folder, name, member)
    columns[KEY_COLUMN] = datasets.Value("string")
    columns[URL_COLUMN] = datasets.Value("string")
    return datasets.Features(columns)


def load(folder: str, split: str | None = None, preset: str | None = None, **load_dataset_args):
    """The dataset as a ``datasets.Dataset`` through ``load_dataset("webdataset", …)`` with
    ``features(folder)``: every sample in key order, or those of ``split`` ('train', 'val',
    'test', 'test-A', …) of ``preset`` (default: the manifest's ``default_split``), in the split's
    order. ``load_dataset_args`` go to ``load_dataset`` (``cache_dir``, ``num_proc``, …;
    ``writer_batch_size`` defaults to ``WRITER_BATCH_SAMPLES``). Columns as
    ``features``; ``.with_format("numpy", dtype=None)`` (or ``"torch"``) gives arrays in their own
    dtypes (without ``dtype=None`` every floating array is cast to float32): ``vertices.npy``
    (T, V, 3) float32 normalised, ``audio.npy`` (N,) float32 16 kHz mono, the whole recording, whose
    first ``json["audio_aligned"][1]`` samples are aligned with the T frames."""
    from fxh_data.dataset.reader import PreparedDataset

    datasets = _datasets()
    manifest = load_manifest(folder)
    keys = PreparedDataset(manifest).split(split, preset) if split else None
    shards = [os.path.join(folder, sh.name) for sh in manifest.shards]
    args = {"writer_batch_size": WRITER_BATCH_SAMPLES, **load_dataset_args}
    hf = datasets.load_dataset("webdataset", data_files={DATA_FILES_SPLIT: shards}, features=features(folder),
                               split=DATA_FILES_SPLIT, **args)
    if keys is None:
        return hf
    position = {k: i for i, k in enumerate(hf[KEY_COLUMN])}
    return hf.select([position[k] for k in keys])
