"""``fxh-predict``: a recording of any rate and length → a mesh sequence in raw units.

Memory stays bounded on long recordings: the encoder runs on windows (with context on both
sides, whose frames are discarded), the GRU carries its state from window to window, and frames
are written to a memory-mapped ``.npy`` as they come. A recording shorter than one window goes
through in one pass, exactly as in training. The fxh alignment sees the recording padded or cut to
the frames' own samples (round(N·fps/16000) frames), as in training; the upstream alignment sees
it whole, as the authors' predict script does.

The ``.npy`` is written under a temporary name unique to the process and renamed when complete:
on any error or interruption the temporary file goes and ``out`` is as it was.

``Predictor`` is what ``fxh-predict`` does, for a script: a run of fxh-train (its best or last
checkpoint) or the authors' released ``.pth``, with the templates and statistics that map its
output to raw units, and the defaults for the conditioning.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from fxh_data.animation import write_mesh_frames
from fxh_data.corpora import UNLABELLED_EMOTION
from fxh_data.errors import DatasetError
from fxh_data.io.atomic import replacing
from fxh_data.io.audio import decode_audio
from fxh_data.io.outdir import OutputFolder, check_new_file
from fxh_data.normalize import SubjectStats, denormalise
from fxh_data.reader import PreparedDataset

from .checkpoint import RELEASED_SUFFIXES, CheckpointError, pointers_naming, resolve
from .facexhubert import FaceXHuBERT, emotion_input, one_hot
from .modes import FXH, POINTERS, UPSTREAM

WINDOW_S = 20.0
CONTEXT_S = 2.0


def predict_file(model: FaceXHuBERT, audio_path: str, out: str, template: np.ndarray, stats: SubjectStats,
                 condition: int, emotion: int, faces: np.ndarray | None = None, frame_format: str | None = None,
                 intensity: int | None = None,
                 window_s: float = WINDOW_S, context_s: float = CONTEXT_S, progress: bool = False) -> dict:
    """Drive ``model`` (``fxh_model.checkpoint.load_run``) with the recording ``audio_path`` (any
    format libsndfile reads, any rate, channel count and length; decoded to 16 kHz mono) and write
    ``out``: a .npy of (T, V, 3) float32 in the corpus' raw units (BIWI mm), T = round(seconds ·
    fps) frames at the model's rate. ``template``: (V, 3) float32 normalised (the subject's
    ``PreparedDataset.template``), ``stats``: its ``SubjectStats`` (``PreparedDataset.stats``), which
    map the output back to raw units; ``condition``: index into ``model.cfg.subjects`` of the
    training subject whose style conditions the output; ``emotion``: index into ``model.cfg.emotions``
    (BIWI: 0 neutral, 1 expressive), ``intensity``: one of ``model.cfg.intensities`` or None.
    ``frame_format`` 'obj' or 'ply' (with ``faces``, (F, 3) int) also writes one mesh per frame into
    ``<out stem>_frames/``. ``window_s``, ``context_s``: seconds per encoder window and of context on
    each side; ``progress``: a bar on stderr, advanced a window at a time (none for one window).
    Returns {"npy": out,
    "frames": T, "seconds": T / fps, "audio": {"sample_rate", "channels", "samples"} of the
    recording as read, and "frames_dir" with ``frame_format``}. ``out`` is replaced if it exists
    (``fxh-predict`` refuses that without --force)."""
    from fxh_data.progress import bar

    if frame_format:
        check_frames_folder(frames_folder(out))
    with open(audio_path, "rb") as f:
        samples, info = decode_audio(f.read(), audio_path)
    fps = model.cfg.output_fps
    spf = model.samples_per_frame()
    frames = max(1, int(round(len(samples) / spf)))
    if model.cfg.alignment == FXH:
        need = int(round(frames * spf))
        samples = np.pad(samples, (0, max(0, need - len(samples))))[:need]
    samples = samples.astype(np.float64)
    # whole-utterance standardisation
    x = ((samples - samples.mean()) / np.sqrt(samples.var() + 1e-7)).astype(np.float32)
    device = next(model.parameters()).device
    n_subjects = len(model.cfg.subjects)
    cond = one_hot(condition, n_subjects).to(device)
    emo = emotion_input(model.cfg.emotions, model.cfg.intensities, emotion, intensity).to(device)
    tmpl = torch.from_numpy(np.asarray(template, np.float32))[None].to(device)
    window, context = max(1, int(window_s * fps)), int(context_s * fps)
    with replacing(out) as tmp:
        result = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(frames, template.shape[0], 3))
        state = None
        shown = bar(total=frames, desc="predict", unit="frame", disable=not progress or frames <= window)
        with torch.no_grad(), shown:
            for start in range(0, frames, window):
                stop = min(frames, start + window)
                lo, hi = max(0, start - context), min(frames, stop + context)
                end = len(x) if hi == frames else int(round(hi * spf))  # the last window to the recording's end
                seg = torch.from_numpy(x[int(round(lo * spf)):end])[None].to(device)
                feats = model.features(seg, hi - lo)[:, start - lo:stop - lo]
                verts, state = model.decode(feats, cond, emo, tmpl, state)
                result[start:stop] = denormalise(verts[0].cpu().numpy(), stats).astype(np.float32)
                shown.update(stop - start)
        result.flush()
        del result
    written = {"npy": out, "frames": frames, "seconds": frames / fps, "audio": {
        "sample_rate": info.sample_rate, "channels": info.channels, "samples": info.samples}}
    if frame_format:
        written["frames_dir"] = write_frames(out, faces, frame_format)
    return written


def frames_folder(npy: str) -> str:
    """Where ``--frames`` puts one mesh per frame of ``npy``: ``<stem>_frames/`` beside it."""
    return os.path.splitext(npy)[0] + "_frames"


def check_frames_folder(folder: str) -> None:
    """Refuse now, before a long prediction, a frames folder that ``write_mesh_frames`` would
    refuse after it (one that is not new, empty or fxh's own); leave no trace of the check."""
    claimed = OutputFolder(folder, "frames").claim()
    claimed.release()
    claimed.remove_if_created()


def write_frames(npy: str, faces: np.ndarray, fmt: str) -> str:
    """One mesh file per frame of a (T, V, 3) .npy, beside it in ``<stem>_frames/``."""
    folder = frames_folder(npy)
    write_mesh_frames(np.load(npy, mmap_mode="r"), faces, folder, fmt)
    return folder


@dataclass(frozen=True)
class Checkpoint:
    """The weights a ``Predictor`` uses: ``path``, the weights file (a run's .safetensors or the
    released .pth); ``which``, the pointer of the run that picked it (best or last; None where a
    checkpoint or a .pth was named); ``pointers``, every pointer of the run that names it;
    ``epoch``, the checkpoint's (None for a .pth, or where its metadata has none)."""

    path: str
    which: str | None
    pointers: tuple[str, ...]
    epoch: int | None
    released: bool

    def to_json(self) -> dict:
        """``fxh-predict --json``'s "weights": {"path", "released", "epoch"}."""
        epoch = None if self.released else "unknown" if self.epoch is None else self.epoch
        return {"path": self.path, "released": self.released, "epoch": epoch}


def released(source: str) -> bool:
    """Whether ``source`` names the authors' released weights (a .pth), not a run of fxh-train."""
    return source.endswith(RELEASED_SUFFIXES)


def pick_weights(source: str, checkpoint: str | None = None) -> tuple[str, str, str | None]:
    """(weights file, run directory, the pointer that picked it or None) of a run: ``source`` a run
    directory and ``checkpoint`` "best", "last" or None (best, else last), or the path of one of
    its checkpoint folders (or the weights file in one); or ``source`` itself a checkpoint folder
    or weights file (``checkpoint`` None)."""
    if checkpoint is not None and checkpoint not in POINTERS:
        weights, run = resolve(checkpoint)
        if not (os.path.isdir(source) and os.path.samefile(source, run)):
            raise CheckpointError(f"{checkpoint}: not a checkpoint of the run {source}")
        return weights, run, None
    weights, run = resolve(source, checkpoint)
    if not os.path.samefile(source, run):  # a checkpoint folder or weights file, named
        return weights, run, None
    return weights, run, checkpoint or pointers_naming(run, weights)[0]


def check_request(source: str, audio_path: str, out: str, force: bool = False, checkpoint: str | None = None,
                  dataset: str | None = None) -> None:
    """What ``Predictor.predict`` would refuse late, refused before a model is loaded: a recording
    that is not there; an ``out`` that exists (unless ``force``) or is, or lies in, something read
    (the recording, the run, the dataset), even with ``force``."""
    if not os.path.isfile(audio_path):
        raise DatasetError(f"{audio_path}: no such recording (a wav or flac file)")
    run = "" if released(source) else pick_weights(source, checkpoint)[1]
    check_new_file(out, force, inputs=(audio_path, source, run, dataset or ""))


@dataclass
class Predictor:
    """A model ready to drive with recordings: ``model`` (eval mode), ``templates`` subject →
    (V, 3) float32 normalised template and ``stats`` subject → ``SubjectStats`` (from the dataset
    given, else the run's own), ``faces`` (F, 3) int, and the ``checkpoint`` used."""

    model: FaceXHuBERT
    templates: dict[str, np.ndarray]
    stats: dict[str, SubjectStats]
    faces: np.ndarray
    checkpoint: Checkpoint

    @classmethod
    def from_checkpoint(cls, source: str, checkpoint: str | None = None, device: str = "auto",
                        dataset: str | None = None, alignment: str | None = None) -> Predictor:
        """``source``: a run directory of fxh-train (``checkpoint`` "best", "last", None for best
        else last, or the path of one of its checkpoint folders), a checkpoint folder or the weights
        file in one, or the authors' released .pth (BIWI's 14 subjects, in the order it was trained
        with; needs ``dataset``). ``dataset``: a prepared dataset whose templates and statistics
        to use, refused unless it has the model's vertex count, frame rate and normalisation.
        ``device``: auto (cuda, then mps, then cpu) or a torch device; ``alignment``: instead of
        the model's own (the run's; upstream for a .pth)."""
        from fxh_data.corpora.biwi import SUBJECTS

        from .checkpoint import RELEASED_RECIPE, check_fits, dataset_terms, load_released, load_run, weights_metadata
        from .train import pick_device

        if released(source):
            if checkpoint:
                raise ValueError(f"--checkpoint {checkpoint} picks a checkpoint of a run directory; "
                                 f"{source} is a released .pth")
            if not dataset:
                raise ValueError("a released .pth carries no templates: give --dataset PREPARED_DIR")
            # upstream's predict.py conditions on --train_subjects, all of BIWI's subjects in this order
            model = load_released(source, list(SUBJECTS), pick_device(device), alignment=alignment or UPSTREAM)
            trained = {"vertices": model.cfg.n_vertices, "fps": model.cfg.output_fps, "recipe": RELEASED_RECIPE}
            used = Checkpoint(source, None, (), None, True)
        else:
            weights, run, which = pick_weights(source, checkpoint)
            model, config, _ = load_run(weights, pick_device(device), alignment=alignment)
            trained = dataset_terms(config["dataset"])
            used = Checkpoint(weights, which, tuple(pointers_naming(run, weights)),
                              weights_metadata(weights).get("epoch"), False)
        if dataset:
            ds = PreparedDataset(dataset)
            check_fits(trained, ds.manifest, source, dataset)
            return cls(model, {s: ds.template(s) for s in ds.subjects}, {s: ds.stats(s) for s in ds.subjects},
                       ds.faces, used)
        with np.load(os.path.join(run, "templates.npz"), allow_pickle=False) as z:
            templates = {k.split(".")[0]: z[k] for k in z.files if k.endswith(".normalised")}
            faces = z["faces"]
        stats = {s: SubjectStats.from_json(d) for s, d in config["dataset"]["normalisation"]["subjects"].items()}
        return cls(model, templates, stats, faces, used)

    @property
    def subjects(self) -> list[str]:
        """The training subjects, whose styles condition the output (the one-hot's order)."""
        return self.model.cfg.subjects

    @property
    def emotions(self) -> list[str]:
        """The emotion labels the model was trained with."""
        return self.model.cfg.emotions

    @property
    def intensities(self) -> list[int]:
        """The emotion intensities the model was trained with (none for data without)."""
        return self.model.cfg.intensities

    def predict(self, audio_path: str, out: str, subject: str | None = None, condition: str | None = None,
                emotion: str | None = None, intensity: int | None = None, frames: str | None = None,
                progress: bool = False, stream: dict | None = None) -> dict:
        """``predict_file`` of the recording ``audio_path`` into ``out`` ((T, V, 3) float32 .npy, raw
        units; replaced if it exists): ``subject``'s template (default the first training subject),
        conditioned on the training subject ``condition`` (default ``subject`` where it is one,
        else the first), the emotion label ``emotion`` (default neutral where the model has it,
        else its first) at ``intensity`` (default the lowest, for data with intensities);
        ``frames`` 'obj' or 'ply' also writes one mesh per frame. ``stream``: predict as from a live
        stream instead (``fxh_model.stream.stream_file``), with its ``chunk_s`` and ``lookahead_s``
        where given (None: the defaults). Returns predict_file's record
        with fps, subject, condition, emotion, intensity, alignment and ``weights``
        (``Checkpoint.to_json``): ``fxh-predict --json``."""
        from .evaluate import model_emotion

        cfg = self.model.cfg
        subject = subject or self.subjects[0]
        if subject not in self.templates:
            raise ValueError(f"no template for subject {subject!r} (have {', '.join(self.templates)})")
        condition = condition or (subject if subject in self.subjects else self.subjects[0])
        if condition not in self.subjects:
            raise ValueError(f"--condition {condition!r} is not a training subject ({', '.join(self.subjects)})")
        emotion = emotion or (UNLABELLED_EMOTION if UNLABELLED_EMOTION in self.emotions else self.emotions[0])
        if intensity is not None and not self.intensities:
            raise ValueError(f"--intensity {intensity}: the model was trained on data without intensities")
        intensity = intensity if intensity is not None else (self.intensities[0] if self.intensities else None)
        index = model_emotion(cfg, emotion, intensity, "--emotion/--intensity")
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        inputs = (self.model, audio_path, out, self.templates[subject], self.stats[subject],
                  self.subjects.index(condition), index, self.faces, frames)
        if stream is None:
            r = predict_file(*inputs, intensity=intensity, progress=progress)
        else:
            from .stream import stream_file

            r = stream_file(*inputs, intensity=intensity, progress=progress,
                            **{k: v for k, v in stream.items() if v is not None})
        return {**r, "fps": cfg.output_fps, "subject": subject, "condition": condition, "emotion": emotion,
                "intensity": intensity, "alignment": cfg.alignment, "weights": self.checkpoint.to_json()}
