"""The model card written beside an exported ONNX predictor (``fxh_model.export.onnx``): one JSON
object, ``<stem>.card.json`` beside ``<stem>.onnx``, that says what the graph's inputs and outputs
are (shapes, dtypes, units, rates), what the model was trained on (the dataset's seal, its motion
representation, subjects, emotions, intensities, normalisation statistics), how (training options,
architecture), how well (an ``fxh-eval --json`` table where one was given) and which files it goes
with (the ``.onnx`` and the templates ``.npz``, by sha256). Torch-free: ``fxh-predict`` reads it
to run the graph on onnxruntime alone.

``read_card`` trusts nothing: a missing, mistyped or unknown field, or a file whose sha256 is not
the card's, is one ``CheckpointError`` line naming the file.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field

from fxh_data.dataset.codec import CHOICES, Record
from fxh_data.errors import CheckpointError, DatasetError, InputError
from fxh_data.io.archive import open_regular
from fxh_data.motion.representation import Representation
from fxh_model.modes import ALIGNMENTS

CARD_FORMAT = "fxh-onnx-model-card/1"
CARD_SUFFIX = ".card.json"
TEMPLATES_SUFFIX = ".templates.npz"  # the subjects' normalised templates and the faces, as a run's templates.npz
ONNX_SUFFIX = ".onnx"
DTYPES = ("float32", "float64", "int64")


def card_path(onnx_path: str) -> str:
    """``<stem>.card.json`` beside ``<stem>.onnx``."""
    return os.path.splitext(onnx_path)[0] + CARD_SUFFIX


def templates_path(onnx_path: str) -> str:
    """``<stem>.templates.npz`` beside ``<stem>.onnx``."""
    return os.path.splitext(onnx_path)[0] + TEMPLATES_SUFFIX


@dataclass(frozen=True, kw_only=True)
class TensorSpec(Record, what="model card tensor"):
    """One input or output of the graph: its ``name``, ``dtype``, ``shape`` (each axis a number or the
    name of a dynamic axis), ``unit`` and what it is."""

    name: str
    dtype: str = field(metadata={CHOICES: DTYPES})
    shape: tuple[str, ...]
    unit: str
    description: str


@dataclass(frozen=True, kw_only=True)
class ModelCard(Record, what="model card"):
    """What an exported predictor is (module docstring). ``architecture``: the model's config
    (``ModelConfig`` less the fields written here: vertices, subjects, emotions, intensities,
    alignment, fps); ``stats``: subject → ``SubjectStats`` JSON, which map the output to raw units;
    ``dataset``: the run's record of its dataset (preset, synthetic, normalisation, …);
    ``training``: fxh-train's options (None for the authors' released weights); ``weights``: the
    checkpoint exported ({"path", "released", "epoch", "sha256"}); ``evaluation``: an
    ``fxh-eval --json`` result, or None."""

    format: str = field(metadata={CHOICES: (CARD_FORMAT,)})
    fxh_version: str
    onnx_file: str
    onnx_sha256: str
    opset: int
    exporter: str
    templates_file: str
    templates_sha256: str
    sample_rate: int
    fps: float
    alignment: str = field(metadata={CHOICES: ALIGNMENTS})
    motion: Representation
    subjects: tuple[str, ...]
    emotions: tuple[str, ...]
    intensities: tuple[int, ...]
    manifest_sha256: str | None
    stats: dict[str, dict]
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    architecture: dict
    dataset: dict
    training: dict | None
    weights: dict
    evaluation: dict | None

    def check(self, what: str) -> None:
        for name in (self.onnx_file, self.templates_file):
            if os.path.basename(name) != name or name in ("", ".", ".."):
                raise DatasetError(f"{what}: {name!r} is not a file name beside the card")
        if not self.subjects or not self.emotions:
            raise DatasetError(f"{what}: no subjects or no emotions: nothing to condition on")
        for name in ("gru_layers", "gru_hidden"):
            value = self.architecture.get(name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise DatasetError(f"{what}: architecture field {name!r} is {value!r}, expected a positive integer")
        if not self.stats and self.motion.is_vertices:  # a channel model predicts its motion itself
            raise DatasetError(f"{what}: no subject's normalisation statistics: no template to map the output to")


def sha256_file(path: str) -> str:
    """The hex sha256 of a regular file, read a block at a time."""
    h = hashlib.sha256()
    with open_regular(path) as f:
        while chunk := f.read(8 << 20):
            h.update(chunk)
    return h.hexdigest()


def read_card(onnx_path: str) -> ModelCard:
    """The card beside ``onnx_path``, its ``.onnx`` and templates checked against the sha256 it records.
    CheckpointError (one line naming the file) for a card that is missing, unreadable or malformed, or a
    file that is not the one the card describes."""
    path = card_path(onnx_path)
    if not os.path.exists(path):
        raise CheckpointError(f"{onnx_path}: no model card beside it ({os.path.basename(path)}, written by "
                        "fxh-predict --export-onnx)")
    try:
        with open_regular(path) as f:
            card = ModelCard.from_json(json.loads(f.read().decode("utf-8")), path)
    except InputError as exc:
        raise CheckpointError(f"{path}: unreadable model card ({exc.message})") from None
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and json's errors are ValueErrors
        raise CheckpointError(f"{path}: unreadable model card ({exc})") from None
    except DatasetError as exc:
        raise CheckpointError(str(exc)) from None
    folder = os.path.dirname(onnx_path)
    if card.onnx_file != os.path.basename(onnx_path):
        raise CheckpointError(f"{path}: the card describes {card.onnx_file}, not {os.path.basename(onnx_path)}")
    for name, digest in ((card.onnx_file, card.onnx_sha256), (card.templates_file, card.templates_sha256)):
        file = os.path.join(folder, name)
        try:
            got = sha256_file(file)
        except (InputError, OSError) as exc:
            raise CheckpointError(f"{file}: unreadable ({getattr(exc, 'message', exc)}); {path} names it") from None
        if got != digest:
            raise CheckpointError(f"{file}: sha256 {got[:12]}… is not the {digest[:12]}… its card {path} records: "
                            "not the file that was exported")
    return card
