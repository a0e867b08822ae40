"""``fxh-predict``: a recording of any rate and length → a mesh sequence in raw units (a weights or
parameters model: its (T, C) motion and the channel names beside it, ``fxh_model.inference.files``).

Memory stays flat whatever the recording's length: the recording is read twice, a block at a time
(``fxh_data.io.audio.open_audio_file``), once for the whole utterance's mean and variance
(``recording_moments``) and once for the windows, each standardised with them and encoded with
context on both sides (whose frames are discarded) as ``fxh_model.inference.stream.StreamingPredictor``'s
groups with those fixed moments; the GRU carries its state from window to window and frames are
appended to the ``.npy`` as they come. A recording shorter than one window goes through in one pass,
exactly as in training. The fxh alignment sees the recording padded or cut to the frames' own
samples (round(N·fps/16000) frames), as in training; the upstream alignment sees it whole, as the
authors' predict script does.

The ``.npy`` is written under a temporary name unique to the process and renamed when complete:
on any error or interruption the temporary file goes and ``out`` is as it was.

``Predictor`` is what ``fxh-predict`` does, for a script: a run of fxh-train (its best or last
checkpoint) or the authors' released ``.pth``, with the templates and statistics that map its
output to raw units, and the defaults for the conditioning.
"""

from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass

import numpy as np

from fxh_data.corpora import UNLABELLED_EMOTION
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import DatasetError, InputError, UsageError
from fxh_data.io.atomic import replacing
from fxh_data.io.audio import AudioInfo, open_audio_file
from fxh_data.io.outdir import check_new_file
from fxh_data.prepare.normalize import SubjectStats
from fxh_model.checkpoint import RELEASED_SUFFIXES, CheckpointError, pointers_naming, resolve
from fxh_model.inference.files import (
    STDIN,
    channels_file,
    check_frames_folder,
    frames_folder,
    is_pipe,
    write_channels,
    write_frames,
    write_npy_header,
)
from fxh_model.inference.stream import Moments, StreamingPredictor
from fxh_model.modes import FXH, POINTERS, UPSTREAM
from fxh_model.network.facexhubert import FaceXHuBERT

WINDOW_S = 20.0
CONTEXT_S = 2.0


def predict_file(model: FaceXHuBERT, audio_path: str, out: str, template: np.ndarray, stats: SubjectStats | None,
                 condition: int, emotion: int, faces: np.ndarray | None = None, frame_format: str | None = None,
                 intensity: int | None = None,
                 window_s: float = WINDOW_S, context_s: float = CONTEXT_S, progress: bool = False) -> dict:
    """Drive ``model`` (``fxh_model.checkpoint.load_run``) with the recording ``audio_path`` (a
    regular file in any format libsndfile reads, any rate, channel count and length; decoded to
    16 kHz mono) and write ``out``: a .npy of (T, V, 3) float32 in the corpus' raw units (BIWI mm),
    T = round(seconds · fps) frames at the model's rate. ``template``: (V, 3) float32 normalised (the
    subject's ``PreparedDataset.template``), ``stats``: its ``SubjectStats`` (``PreparedDataset.stats``),
    which map the output back to raw units; ``condition``: index into ``model.cfg.subjects`` of the
    training subject whose style conditions the output; ``emotion``: index into ``model.cfg.emotions``
    (BIWI: 0 neutral, 1 expressive), ``intensity``: one of ``model.cfg.intensities`` or None.
    ``frame_format`` 'obj' or 'ply' (with ``faces``, (F, 3) int) also writes one mesh per frame into
    ``<out stem>_frames/``. A weights or parameters model (``model.cfg.motion``): ``template`` zeros (C,),
    ``stats`` None, ``out`` (T, C) float32 in the model's channel order and its channel sidecar
    (``files.channels_file``, written before ``out`` is renamed into place; "channels_file" in the
    record). ``window_s``, ``context_s``: seconds per encoder window and of context on
    each side; ``progress``: a bar on stderr, advanced a window at a time (none for one window).
    Returns {"npy": out,
    "frames": T, "seconds": T / fps, "audio": {"sample_rate", "channels", "samples"} of the
    recording as read, and "frames_dir" with ``frame_format``}. ``out`` is replaced if it exists
    (``fxh-predict`` refuses that without --force). InputError (one line) for a recording that is
    unreadable, not a regular file, or changed between the two passes."""
    from fxh_data.progress import bar

    if frame_format:
        check_frames_folder(frames_folder(out))
    before = _identity(audio_path)
    moments, frames, info = recording_moments(model, audio_path)
    fps = model.cfg.output_fps
    window, context = max(1, int(window_s * fps)), int(context_s * fps)
    # the stream's groups with fixed moments, chunk = window and look-ahead = context, are these windows
    predictor = StreamingPredictor(model, template, stats, condition, emotion, intensity, chunk_s=window / fps,
                                   lookahead_s=context / fps, context_s=context / fps, moments=moments)
    with replacing(out) as tmp:
        with open(tmp, "wb") as f:
            write_npy_header(f, frames, predictor.frame_shape)
            with bar(total=frames, desc="predict", unit="frame", disable=not progress or frames <= window) as shown:
                for chunk in predictor.frames(open_audio_file(audio_path)[1]):
                    f.write(chunk.tobytes())
                    shown.update(len(chunk))
            if predictor.emitted != frames or _identity(audio_path) != before:
                raise InputError(audio_path, "the recording changed while it was read", "unreadable")
            f.flush()
            os.fsync(f.fileno())
        sidecar = None if model.cfg.motion is None else write_channels(out, model.cfg.motion)
    written = {"npy": out, "frames": frames, "seconds": frames / fps, "audio": {
        "sample_rate": info.sample_rate, "channels": info.channels, "samples": info.samples},
        **({} if sidecar is None else {"channels_file": sidecar})}
    if frame_format:
        written["frames_dir"] = write_frames(out, faces, frame_format)
    return written


def recording_moments(model: FaceXHuBERT, audio_path: str) -> tuple[Moments, int, AudioInfo]:
    """Pass 1 over the recording, a block at a time: the ``Moments`` (float64 count, mean and sum
    of squared deviations, Chan et al.'s update per block) of the 16 kHz samples the model sees,
    its frame count T = max(1, round(N·fps/16000)) for N samples, and its AudioInfo. With the fxh
    alignment the samples are those padded with zeros or cut to the frames' own round(T·16000/fps),
    as in training: the last ceil(16000/fps) samples are held back until N, and so the cut, is known."""
    spf = model.samples_per_frame()
    held = math.ceil(spf) if model.cfg.alignment == FXH else 0
    info, chunks = open_audio_file(audio_path)
    moments, tail, n = Moments(), np.empty(0, np.float32), 0
    for chunk in chunks:
        n += len(chunk)
        tail = np.concatenate([tail, chunk])
        moments.add(tail[:max(0, len(tail) - held)])
        tail = tail[max(0, len(tail) - held):]
    frames = max(1, int(round(n / spf)))
    if held:
        need = int(round(frames * spf))  # at least n − held: the cut falls in the tail
        moments.add(tail[:max(0, need - moments.count)])
        moments.add(np.zeros(max(0, need - n), np.float32))
    return moments, frames, info


def _identity(path: str) -> tuple[int, int, int, int]:
    """(device, inode, size, modification time in ns) of a regular file: what tells whether it
    changed between two reads. InputError for anything else (a pipe cannot be read twice)."""
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, "not a regular file: offline prediction reads the recording twice "
                               "(save it to a file, or use --stream)", "unreadable")
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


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
                  dataset: str | None = None, stream: bool = False) -> None:
    """What ``Predictor.predict`` would refuse late, refused before a model is loaded: a recording
    that is not there (with ``stream``, one named ``STDIN`` or a pipe, read once, is); an ``out``
    that exists (unless ``force``) or is, or lies in, something read (the recording, the run, the
    dataset), even with ``force``; the same of a weights or parameters model's channel sidecar."""
    from fxh_model.checkpoint import read_run_config

    if not (stream and is_pipe(audio_path)) and not os.path.isfile(audio_path):
        hint = "" if stream else "; a pipe or - (the standard input) with --stream"
        raise DatasetError(f"{audio_path}: no such recording (a wav or flac file{hint})")
    run = "" if released(source) else pick_weights(source, checkpoint)[1]
    recording = "/dev/stdin" if audio_path == STDIN else audio_path
    inputs = (recording, source, run, dataset or "")
    check_new_file(out, force, inputs=inputs)
    if run and read_run_config(run)["model"].get("motion") is not None:
        check_new_file(channels_file(out), force, inputs=inputs)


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
        from fxh_model.checkpoint import (
            RELEASED_RECIPE,
            check_fits,
            dataset_terms,
            load_released,
            load_run,
            weights_metadata,
        )
        from fxh_model.device import pick_device

        if released(source):
            if checkpoint:
                raise UsageError(f"--checkpoint {checkpoint} picks a checkpoint of a run directory; "
                                 f"{source} is a released .pth")
            if not dataset:
                raise UsageError("a released .pth carries no templates: give --dataset PREPARED_DIR")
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
        if model.cfg.motion is not None:  # channels: no template, no normalisation, no faces
            if dataset:
                check_fits(trained, PreparedDataset(dataset).manifest, source, dataset)
            return cls(model, {}, {}, np.zeros((0, 3), np.int64), used)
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
        stream instead (``fxh_model.inference.stream.stream_file``), with its ``chunk_s`` and ``lookahead_s``
        where given (None: the defaults). Returns predict_file's record
        with fps, subject, condition, emotion, intensity, alignment and ``weights``
        (``Checkpoint.to_json``): ``fxh-predict --json``."""
        from fxh_model.evaluation.evaluate import model_emotion

        cfg = self.model.cfg
        subject = subject or self.subjects[0]
        if cfg.motion is not None and frames:
            raise UsageError(f"--frames {frames} writes meshes, and this model predicts {len(cfg.channels)} channels "
                             "(no vertices): decode its output through a rig with fxh-data decode")
        if cfg.motion is None and subject not in self.templates:
            raise UsageError(f"no template for subject {subject!r} (have {', '.join(self.templates)})")
        condition = condition or (subject if subject in self.subjects else self.subjects[0])
        if condition not in self.subjects:
            raise UsageError(f"--condition {condition!r} is not a training subject ({', '.join(self.subjects)})")
        emotion = emotion or (UNLABELLED_EMOTION if UNLABELLED_EMOTION in self.emotions else self.emotions[0])
        if intensity is not None and not self.intensities:
            raise UsageError(f"--intensity {intensity}: the model was trained on data without intensities")
        intensity = intensity if intensity is not None else (self.intensities[0] if self.intensities else None)
        index = model_emotion(cfg, emotion, intensity, "--emotion/--intensity")
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        template, stats = (self.templates[subject], self.stats[subject]) if cfg.motion is None else \
            (np.zeros(cfg.width, np.float32), None)  # a channel model predicts the motion itself
        inputs = (self.model, audio_path, out, template, stats, self.subjects.index(condition), index, self.faces,
                  frames)
        if stream is None:
            r = predict_file(*inputs, intensity=intensity, progress=progress)
        else:
            from fxh_model.inference.stream import stream_file

            r = stream_file(*inputs, intensity=intensity, progress=progress,
                            **{k: v for k, v in stream.items() if v is not None})
        return {**r, "fps": cfg.output_fps, "subject": subject, "condition": condition, "emotion": emotion,
                "intensity": intensity, "alignment": cfg.alignment, "weights": self.checkpoint.to_json(),
                **({} if cfg.motion is None else {"motion": cfg.motion})}
