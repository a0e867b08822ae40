"""Checkpoints: safetensors weights + JSON (never pickle); the authors' released ``.pth``.

A run directory holds ``.fxh-run`` (the marker, written first: fxh-train writes only into a new or
empty folder or one with this marker), ``config.json`` (model config, the dataset's normalisation
and subjects, training options), ``templates.npz`` (copied from the dataset), ``checkpoints/``,
``metrics.jsonl``, ``metrics.csv`` and ``loss.png``.

``checkpoints/`` holds one folder per saved checkpoint, ``epoch-NNNN-<id>/`` (``weights.safetensors``,
``optim.safetensors``: the optimiser state and the torch RNG, ``state.json``: epoch, best validation
loss, the optimiser's hyper-parameters and the metrics so far), and two pointers, ``last.json`` and
``best.json``, each naming one folder. Every file of a checkpoint is stamped with its epoch and a
random checkpoint id, and each pointer records the sha256 of each of them and of the run's
``config.json``: resuming refuses a folder whose files disagree with its pointer, and a file edited
since it was saved (the optimiser's learning rate in ``state.json``, a tensor's shape in a header).
A save writes and fsyncs a complete new folder, then replaces the pointers (atomic renames), then
removes the folders no pointer names: a kill at any instant leaves each pointer on a whole checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil

import torch

from fxh_data.dataset.records import Manifest
from fxh_data.errors import CheckpointError, InputError
from fxh_data.io.archive import file_kind, open_regular
from fxh_data.io.atomic import write_json
from fxh_model.modes import BEST, LAST, POINTERS, UPSTREAM
from fxh_model.network.encoder import DEFAULT_ENCODER, legacy_key
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig

CONFIG = "config.json"
CHECKPOINTS = "checkpoints"
WEIGHTS, OPTIM, STATE = "weights.safetensors", "optim.safetensors", "state.json"
RELEASED_RECIPE = "faceXhubert"  # the authors' model was trained on FaceXHuBERT's own normalisation
RELEASED_SUFFIXES = (".pth", ".pt")  # the authors' torch.save files (load_released), never a run's
DIGESTS = "sha256"  # a pointer's record of its checkpoint's files and the run config: name → sha256 hex digest


def save_weights(path: str, tensors: dict[str, torch.Tensor], metadata: dict | None = None) -> None:
    """Write ``path`` (in a checkpoint folder that no pointer names yet, so not by rename) and fsync it.
    ``metadata`` values are stored JSON-encoded."""
    from safetensors.torch import save_file

    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, path,
              metadata={k: json.dumps(v) for k, v in (metadata or {}).items()})
    _fsync(path)


def _fsync(path: str) -> None:
    """Flush a file's data, or a folder's entries, to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _regular(path: str) -> str:
    """``path``, where it is a regular file (or a link to one): a fifo, device or folder in a run
    is refused before the libraries that take paths (safetensors, torch) open it and hang."""
    kind = file_kind(path)
    if kind is not None:
        raise CheckpointError(f"{path}: {kind}, not a checkpoint file")
    return path


def load_weights(path: str, sha256: str | None = None, pointer: str | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, read once; with ``sha256`` (what ``pointer`` recorded at
    the save), refused unless the bytes read have that digest."""
    from safetensors.torch import load

    data = _read_checked(path, sha256, pointer)
    try:
        return load(data)
    except Exception as exc:  # safetensors raises SafetensorError
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def _read_checked(path: str, sha256: str | None, pointer: str | None) -> bytes:
    """The bytes of ``path``; CheckpointError when they are not the ``sha256`` that ``pointer``'s
    record gives (None: an unrecorded file, read as it is)."""
    try:
        with open(_regular(path), "rb") as f:
            data = f.read()
    except OSError as exc:
        raise CheckpointError(f"{path}: unreadable ({exc.strerror or exc})") from None
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise CheckpointError(f"{path}: tampered or corrupted checkpoint: its sha256 is not the one {pointer}.json "
                              "recorded when it was saved; refusing to use it")
    return data


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(8 << 20):
            h.update(chunk)
    return h.hexdigest()


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """The optimiser's state as flat tensors (safetensors) plus its JSON-able rest."""
    sd = optimizer.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for name, value in st.items():
            tensors[f"{idx}.{name}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return tensors, {"param_groups": sd["param_groups"]}


def load_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], rest: dict,
                   source: str = OPTIM) -> None:
    """Inverse of ``optimizer_tensors``. CheckpointError (naming ``source``) for a state that does not
    fit the optimiser's parameters: a per-parameter tensor (Adam's moments) of another shape, a
    parameter index it does not have, other parameter groups."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        idx, name = key.split(".", 1)
        if not idx.isdigit() or int(idx) >= len(params):
            raise CheckpointError(f"{source}: optimiser state {key} is of no parameter of the model")
        if value.dim() and value.shape != params[int(idx)].shape:
            raise CheckpointError(f"{source}: optimiser state {key} has shape {list(value.shape)}, its parameter "
                                  f"{list(params[int(idx)].shape)}")
        state.setdefault(int(idx), {})[name] = value
    try:
        optimizer.load_state_dict({"state": state, "param_groups": rest["param_groups"]})
    except (ValueError, KeyError, TypeError) as exc:  # torch's own checks of the groups
        raise CheckpointError(f"{source}: optimiser state does not fit the model ({exc})") from None


def save_checkpoint(run: str, weights: dict[str, torch.Tensor], optim: dict[str, torch.Tensor], state: dict,
                    pointers: tuple[str, ...]) -> str:
    """Write the checkpoint of epoch ``state["epoch"]`` as a new folder, point ``pointers`` (LAST
    and/or BEST) at it, remove what no pointer names any more; returns the folder's name.
    ``weights``, ``optim``: name → tensor; ``state``: JSON-able."""
    root = os.path.join(run, CHECKPOINTS)
    stamp = {"epoch": state["epoch"], "checkpoint": secrets.token_hex(8)}
    name = f"epoch-{stamp['epoch']:04d}-{stamp['checkpoint']}"
    folder = os.path.join(root, name)
    os.makedirs(root, exist_ok=True)
    os.mkdir(folder)
    save_weights(os.path.join(folder, WEIGHTS), weights, stamp)
    save_weights(os.path.join(folder, OPTIM), optim, stamp)
    write_json(os.path.join(folder, STATE), {**state, **stamp})
    _fsync(folder)
    _fsync(root)  # the folder is on disk before a pointer names it
    digests = {f: _sha256_file(os.path.join(folder, f)) for f in (WEIGHTS, OPTIM, STATE)}
    if os.path.exists(os.path.join(run, CONFIG)):  # every run has one; a bare checkpoint folder (tests) none
        digests[CONFIG] = _sha256_file(os.path.join(run, CONFIG))
    for pointer in pointers:
        write_json(os.path.join(root, f"{pointer}.json"), {"folder": name, **stamp, DIGESTS: digests})
    _fsync(root)
    remove_unreferenced(run)
    return name


def read_json(path: str, what: str):
    """A JSON file of a run (``what`` it is, for the one-line CheckpointError when unreadable)."""
    try:
        with open_regular(path) as f:
            return json.load(f)
    except InputError as exc:
        raise CheckpointError(f"{path}: unreadable {what} ({exc.message})") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: unreadable {what} ({exc})") from None


def read_run_config(run: str) -> dict:
    return read_json(os.path.join(run, CONFIG), "run config")


def read_pointer(run: str, pointer: str) -> dict | None:
    """``checkpoints/<pointer>.json`` ({"folder", "epoch", "checkpoint", "sha256": file name →
    digest}; an earlier version's has no "sha256"), None when there is none."""
    path = os.path.join(run, CHECKPOINTS, f"{pointer}.json")
    if not os.path.exists(path):
        return None
    record = read_json(path, "checkpoint pointer")
    if not isinstance(record, dict) or not {"folder", "epoch", "checkpoint"} <= record.keys() \
            or os.path.basename(str(record["folder"])) != record["folder"] \
            or not _digests_ok(record.get(DIGESTS)):
        raise CheckpointError(f"{path}: not a checkpoint pointer")
    return record


def _digests_ok(digests) -> bool:
    """Whether a pointer's "sha256" is absent (an earlier version's pointer) or names every file of
    its checkpoint with a digest."""
    return digests is None or isinstance(digests, dict) and {WEIGHTS, OPTIM, STATE} <= digests.keys() \
        and all(isinstance(v, str) for v in digests.values())


def pointed(run: str) -> dict[str, dict]:
    """The checkpoint folders a run's pointers name: {"best": {"folder": its path, "epoch"}, "last": …}."""
    return {name: {"folder": os.path.join(run, CHECKPOINTS, record["folder"]), "epoch": record["epoch"]}
            for name in POINTERS if (record := read_pointer(run, name)) is not None}


def pointers_naming(run: str, weights: str) -> list[str]:
    """The pointers of ``run`` (in ``POINTERS`` order) that name the checkpoint holding ``weights``."""
    folder = os.path.basename(os.path.dirname(weights))
    return [p for p in POINTERS if (read_pointer(run, p) or {}).get("folder") == folder]


def remove_unreferenced(run: str) -> None:
    """Remove from ``checkpoints/`` everything no pointer names: superseded checkpoints and what a
    killed save left (a partial folder, a pointer's temporary file). Everything there is fxh-train's."""
    root = os.path.join(run, CHECKPOINTS)
    keep = {f"{p}.json" for p in (LAST, BEST)}
    keep |= {r["folder"] for r in (read_pointer(run, p) for p in (LAST, BEST)) if r is not None}
    for name in os.listdir(root):
        path = os.path.join(root, name)
        if name in keep:
            continue
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)


def load_checkpoint(run: str, pointer: str = LAST) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
    """(weights, optimiser tensors, state) of the checkpoint ``pointer`` names, once every file of
    it is checked to carry the pointer's epoch and checkpoint id and, like the run's config, to
    have the sha256 the pointer recorded (a pointer of an earlier version records none)."""
    record = read_pointer(run, pointer)
    if record is None:
        raise CheckpointError(f"{run}: no checkpoints/{pointer}.json: nothing to resume from")
    folder = os.path.join(run, CHECKPOINTS, record["folder"])
    digests = record.get(DIGESTS) or {}
    for name in (WEIGHTS, OPTIM):
        _check_stamp(os.path.join(folder, name), weights_metadata(os.path.join(folder, name)), record, pointer)
    state_path = os.path.join(folder, STATE)
    state = read_json(state_path, "checkpoint state")
    _check_stamp(state_path, state if isinstance(state, dict) else {}, record, pointer)
    if digests:
        _read_checked(os.path.join(run, CONFIG), digests.get(CONFIG), pointer)
        try:
            state = json.loads(_read_checked(state_path, digests[STATE], pointer))
        except ValueError as exc:
            raise CheckpointError(f"{state_path}: unreadable checkpoint state ({exc})") from None
    return (load_weights(os.path.join(folder, WEIGHTS), digests.get(WEIGHTS), pointer),
            load_weights(os.path.join(folder, OPTIM), digests.get(OPTIM), pointer), state)


def weights_metadata(path: str) -> dict:
    """A safetensors file's metadata (JSON-decoded values), read from its header alone."""
    from safetensors import safe_open

    _regular(path)
    try:
        with safe_open(path, framework="pt") as f:
            return {k: json.loads(v) for k, v in (f.metadata() or {}).items()}
    except Exception as exc:  # safetensors raises SafetensorError, OSError; json ValueError
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def _check_stamp(path: str, stamp: dict, record: dict, pointer: str) -> None:
    got = (stamp.get("epoch"), stamp.get("checkpoint"))
    if got != (record["epoch"], record["checkpoint"]):
        raise CheckpointError(f"{path}: inconsistent checkpoint: this file is of epoch {got[0]} (checkpoint {got[1]}), "
                              f"{pointer}.json names epoch {record['epoch']} (checkpoint {record['checkpoint']}); "
                              "refusing to use it")


def resolve(checkpoint: str, pointer: str | None = None) -> tuple[str, str]:
    """A run directory (the checkpoint ``pointer`` names, BEST or LAST; by default its best, else
    its last), one of its checkpoint folders, or the weights file in one → (weights path, run
    directory)."""
    if pointer is not None and pointer not in POINTERS:
        raise CheckpointError(f"no checkpoint pointer {pointer!r}; choose one of {', '.join(POINTERS)}")
    if os.path.isdir(checkpoint) and not os.path.exists(os.path.join(checkpoint, WEIGHTS)):
        for name in POINTERS if pointer is None else (pointer,):
            record = read_pointer(checkpoint, name)
            if record is not None:
                weights = os.path.join(checkpoint, CHECKPOINTS, record["folder"], WEIGHTS)
                _check_stamp(weights, weights_metadata(weights), record, name)
                return weights, checkpoint
        wanted = "best.json or last.json" if pointer is None else f"{pointer}.json"
        raise CheckpointError(f"{checkpoint}: no checkpoint in this run directory (no checkpoints/{wanted})")
    if pointer is not None:
        raise CheckpointError(f"{checkpoint}: not a run directory: there is no {pointer} checkpoint to pick in it")
    weights = os.path.join(checkpoint, WEIGHTS) if os.path.isdir(checkpoint) else checkpoint
    if not os.path.exists(weights):
        raise CheckpointError(f"{checkpoint}: no such file or run directory")
    return weights, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(weights))))


def dataset_terms(dataset: dict) -> dict:
    """What a model's numbers mean, from a run's ``config.json["dataset"]``: vertex count, frame
    rate and normalisation recipe, and a weights or parameters run's representation (JSON)."""
    return _terms(dataset["vertices"], dataset["fps"], dataset["normalisation"]["recipe"],
                  dataset.get("representation"))


def _terms(vertices: int, fps: int, recipe: str, motion: dict | None = None) -> dict:
    return {"vertices": vertices, "fps": fps, "recipe": recipe, **({} if motion is None else {"motion": motion})}


def check_fits(trained: dict, manifest: Manifest, checkpoint: str, dataset: str) -> None:
    """Refuse a dataset unlike the one the model learnt from (``trained``: ``dataset_terms``): on
    another vertex count, frame rate, normalisation or representation (a channel model's channels:
    the same names in the same order) its outputs and metrics mean nothing."""
    motion = None if manifest.motion.is_vertices else manifest.motion.to_json()
    have = _terms(manifest.vertices, manifest.fps, manifest.normalisation.recipe, motion)
    if have != trained:
        raise CheckpointError(f"{checkpoint} was trained on {_describe(trained)}, but {dataset} has {_describe(have)}: "
                              "use a dataset prepared the same way")


def _describe(terms: dict) -> str:
    if "motion" in terms:
        from fxh_data.motion.representation import Representation

        motion = Representation.from_json(terms["motion"], "representation")
        order = "" if motion.kind != "weights" else f" ({', '.join(motion.channels[:3])}…)"
        return f"{motion.describe()}{order} at {terms['fps']:g} fps"
    return f"{terms['vertices']} vertices at {terms['fps']:g} fps with {terms['recipe']} normalisation"


def load_run(checkpoint: str, device: str = "cpu", pointer: str | None = None,
             alignment: str | None = None) -> tuple[FaceXHuBERT, dict, str]:
    """Model (eval mode), the run's config.json and the run directory. ``pointer``: as ``resolve``;
    ``alignment``: instead of the one the run was trained with (its config's)."""
    if checkpoint.endswith(RELEASED_SUFFIXES):
        raise CheckpointError(f"{checkpoint}: a released .pth needs --dataset (its templates); see load_released")
    weights, run = resolve(checkpoint, pointer)
    config = read_run_config(run)
    model = FaceXHuBERT(ModelConfig(**{**config["model"], **({"alignment": alignment} if alignment else {})}),
                        pretrained=False)
    named = pointers_naming(run, weights)  # a pointer's record of the file's digest, where one names it
    digest = (read_pointer(run, named[0]).get(DIGESTS) or {}).get(WEIGHTS) if named else None
    load_into(model, load_weights(weights, digest, named[0] if named else None), weights)
    return model.to(device).eval(), config, run


def load_into(model: FaceXHuBERT, state: dict[str, torch.Tensor], source: str) -> None:
    """``state`` into ``model``; CheckpointError (naming ``source``) unless it holds exactly the
    model's tensors, each of the model's shape."""
    own = model.state_dict()
    missing, unexpected = [k for k in own if k not in state], [k for k in state if k not in own]
    if missing or unexpected:
        raise CheckpointError(f"{source}: weights do not fit the model (missing {missing[:3]}, "
                              f"unexpected {unexpected[:3]})")
    misshapen = [k for k in own if state[k].shape != own[k].shape]
    if misshapen:
        k = misshapen[0]
        raise CheckpointError(f"{source}: weights do not fit the model ({k} has shape {list(state[k].shape)}, the "
                              f"model's is {list(own[k].shape)})")
    model.load_state_dict(state)


def load_released(path: str, subjects: list[str], device: str = "cpu", encoder: str = DEFAULT_ENCODER,
                  alignment: str = UPSTREAM) -> FaceXHuBERT:
    """The authors' ``FaceXHuBERT.pth``: a plain state dict saved with torch 1.10 and the
    transformers-4.7 HuBERT naming. Loaded weights-only, with an explicit key remap; the
    architecture is read off the tensor shapes. The upstream alignment by default: the weights
    were trained without fxh's padding."""
    _regular(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle-free loading refuses anything but tensors and containers
        raise CheckpointError(f"{path}: not a weights-only loadable state dict "
                              f"({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or "fc.weight" not in state or "obj_vector.weight" not in state:
        raise CheckpointError(f"{path}: not a FaceXHuBERT state dict (no fc / obj_vector weights)")
    state = {legacy_key(k): v for k, v in state.items()}
    n_subjects = state["obj_vector.weight"].shape[1]
    if n_subjects != len(subjects):
        raise CheckpointError(f"{path}: trained on {n_subjects} subjects, {len(subjects)} given for conditioning")
    hidden = state["gru.weight_hh_l0"].shape[1]
    layers = sum(1 for k in state if k.startswith("gru.weight_hh_l"))
    cfg = ModelConfig(n_vertices=state["fc.weight"].shape[0] // 3, subjects=list(subjects), gru_layers=layers,
                      gru_hidden=hidden, encoder=encoder, alignment=alignment)
    model = FaceXHuBERT(cfg, pretrained=False)
    load_into(model, state, path)
    return model.to(device).eval()


def write_config(run: str, config: dict) -> None:
    write_json(os.path.join(run, CONFIG), config)
