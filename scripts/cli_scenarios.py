"""Run fxh's console scripts through a fixed list of scenarios and record what each did, to compare two
installs (a refactor's "same outputs and exit codes"):

    python scripts/cli_scenarios.py --bin BEFORE/.venv/bin --out /tmp/scen-before
    python scripts/cli_scenarios.py --bin AFTER/.venv/bin --out /tmp/scen-after
    python scripts/cli_scenarios.py --compare /tmp/scen-before /tmp/scen-after

A run builds a small synthetic corpus once (`fxh-data synth`, each layout), then runs every scenario in
order in OUT/work (the working directory; arguments are relative to it): every command and subcommand,
`--help`, `--json` variants and user errors (missing files, bad option values, an existing output without
--force, a damaged shard, a truncated manifest, an unknown key, a wrong-shape --npy, a non-dataset
folder, --resume mismatches). Each scenario's record, OUT/records/NN_name.json, holds the exit status,
stdout and stderr with the volatile parts normalised (OUT and the tree's paths, timings, progress bars,
versions, dates) and the sha256 of every file the scenario created, changed or removed under OUT/work
(JSON files also hashed after the same normalisation). `--compare` prints the scenarios whose records
differ and exits 1 if any does. Standard library only: any Python 3.11 runs it; the scripts run are
BIN's. Run two installs one after the other, never at once (the timings, not the results, would
suffer).
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

TIMEOUT_S = 600  # one scenario's limit
TEXT_KEPT = 65536  # bytes of a written text file kept in its record, for --compare to show
TINY = ["--encoder", "tiny", "--lr", "1e-3", "--freeze", "all", "--gru-hidden", "16", "--preset", "codetalker",
        "--quiet"]  # tests/model_kit.py's TINY_ARGS
BIWI = ["--subjects", "F1,F3,M4", "--sentences", "1,2,39,41,42,43,79", "--seconds", "0.3"]  # tests/conftest's TINY
ARCHIVES = ["corpus/faces01.tgz", "corpus/faces02.tgz", "corpus/faces03.tgz", "corpus/rest.tgz"]
VOLATILE_KEYS = {"seconds", "elapsed_s", "wall_s", "time_s", "created", "fxh_version", "version", "date",
                 "duration_s", "epoch_seconds", "seconds_per_epoch", "sequences_per_second", "frames_per_second",
                 "peak_rss_mb", "rss_mb"}  # JSON keys whose values are timings, versions or dates


@dataclass(frozen=True)
class Scenario:
    """One command line (argv[0] a console script in BIN; relative paths from the work folder), with an
    optional `setup` run on the work folder first (to build a damaged copy, say)."""

    name: str
    argv: list[str]
    setup: Callable[[Path], None] | None = None
    stdin: bytes | None = None
    env: dict[str, str] = field(default_factory=dict)


# ---- setups: damaged copies and odd inputs, built with the standard library only


def _copy(src: str, dst: str) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        shutil.copytree(w / src, w / dst)
    return run


def _then(*steps: Callable[[Path], None]) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        for s in steps:
            s(w)
    return run


def _flip_shard_byte(folder: str) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        shard = sorted((w / folder).glob("*.tar"))[0]
        data = bytearray(shard.read_bytes())
        data[len(data) // 2] ^= 0xFF
        shard.write_bytes(bytes(data))
    return run


def _remove_shard(folder: str) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        sorted((w / folder).glob("*.tar"))[-1].unlink()
    return run


def _truncate(path: str) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        p = w / path
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return run


def _manifest_key(folder: str, where: str) -> Callable[[Path], None]:
    """An unknown key at the manifest's top level (where="top") or in its first sample (where="sample")."""
    def run(w: Path) -> None:
        p = w / folder / "manifest.json"
        m = json.loads(p.read_text())
        (m if where == "top" else m["samples"][0])["bogus_key"] = 1
        p.write_text(json.dumps(m, indent=1))
    return run


def _canonical_gzip_names(folder: str) -> Callable[[Path], None]:
    """fxh-data synth's archives carry their temporary name, with the writer's pid, in the gzip header
    (FNAME, "faces01.tgz.<pid>.partial"): the digits zeroed in place (same length, the header has no
    CRC), so the inputs' hashes recorded by prepare do not differ from run to run."""
    def run(w: Path) -> None:
        for p in sorted((w / folder).glob("*.tgz")):
            data = bytearray(p.read_bytes())
            m = re.match(rb"\x1f\x8b\x08\x08.{6}[^\x00]*?\.(\d+)\.partial\x00", bytes(data[:512]), re.S)
            if m:
                data[m.start(1):m.end(1)] = b"0" * (m.end(1) - m.start(1))
                p.write_bytes(bytes(data))
    return run


def _write(path: str, data: bytes) -> Callable[[Path], None]:
    def run(w: Path) -> None:
        (w / path).parent.mkdir(parents=True, exist_ok=True)
        (w / path).write_bytes(data)
    return run


def _npy(shape: tuple[int, ...]) -> bytes:
    """A float32 C-order .npy of zeros (format 1.0)."""
    header = f"{{'descr': '<f4', 'fortran_order': False, 'shape': {shape!r}, }}"
    header += " " * (-(10 + len(header) + 1) % 64) + "\n"
    count = 1
    for n in shape:
        count *= n
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + bytes(4 * count)


def _preds_folder(src: str, folder: str) -> Callable[[Path], None]:
    """fxh-predict's output copied into a folder of predictions named after test keys of the dataset."""
    def run(w: Path) -> None:
        (w / folder).mkdir(parents=True, exist_ok=True)
        m = json.loads((w / "ds" / "manifest.json").read_text())
        for s in m["samples"]:
            shutil.copy(w / src, w / folder / f"{s['key']}.npy")
    return run


# ---- the scenarios


def scenarios() -> list[Scenario]:
    S = Scenario
    helps = [S(f"help_{c.replace(' ', '_')}", [*c.split(), "--help"]) for c in (
        "fxh-data", "fxh-data synth", "fxh-data prepare", "fxh-data validate", "fxh-data inspect",
        "fxh-data export", "fxh-data preview", "fxh-train", "fxh-predict", "fxh-eval")]
    return [
        *helps,
        S("version_data", ["fxh-data", "--version"]),
        S("version_train", ["fxh-train", "--version"]),
        S("data_no_command", ["fxh-data"]),
        S("train_no_args", ["fxh-train"]),
        S("predict_no_args", ["fxh-predict"]),
        S("eval_no_args", ["fxh-eval"]),
        S("data_unknown_command", ["fxh-data", "frobnicate"]),
        S("validate_unknown_option", ["fxh-data", "validate", "ds", "--bogus"]),
        # synth
        S("synth_biwi", ["fxh-data", "synth", "corpus", *BIWI, "--quiet"]),
        S("synth_biwi_again", ["fxh-data", "synth", "corpus", *BIWI, "--json"]),
        S("synth_vocaset", ["fxh-data", "synth", "voca", "--layout", "vocaset", "--subjects", "2", "--sentences",
                            "1-2", "--seconds", "0.3", "--quiet"]),
        S("synth_faceformer", ["fxh-data", "synth", "ff", "--layout", "faceformer", "--subjects", "2", "--seconds",
                               "0.3", "--json"]),
        S("synth_table", ["fxh-data", "synth", "mead", "--layout", "table", "--subjects", "2", "--seconds", "0.3",
                          "--quiet"]),
        S("synth_speech", ["fxh-data", "synth", "speech", "--layout", "speech", "--quiet"]),
        S("synth_foreign_folder", ["fxh-data", "synth", "foreign", "--quiet"], _write("foreign/notes.txt", b"mine\n")),
        S("synth_bad_subjects", ["fxh-data", "synth", "v2", "--layout", "vocaset", "--subjects", "F1,F2"]),
        S("synth_bad_seconds", ["fxh-data", "synth", "v3", "--seconds", "100"]),
        S("synth_bad_layout", ["fxh-data", "synth", "v4", "--layout", "nope"]),
        # prepare
        S("prepare_biwi", ["fxh-data", "prepare", *ARCHIVES, "-o", "ds", "--jobs", "1", "--shard-mb", "3"],
          _canonical_gzip_names("corpus")),
        S("prepare_up_to_date", ["fxh-data", "prepare", *ARCHIVES, "-o", "ds", "--jobs", "1", "--shard-mb", "3"]),
        S("prepare_up_to_date_json", ["fxh-data", "prepare", *ARCHIVES, "-o", "ds", "--jobs", "1", "--shard-mb", "3",
                                      "--json"]),
        S("prepare_json_float16", ["fxh-data", "prepare", *ARCHIVES, "-o", "ds16", "--jobs", "1", "--float16",
                                   "--json"]),
        S("prepare_codetalker_folder", ["fxh-data", "prepare", "corpus", "-o", "dsct", "--jobs", "1", "--recipe",
                                        "codetalker", "--quiet"]),
        S("prepare_vocaset", ["fxh-data", "prepare", "--from", "vocaset", "voca", "-o", "dsvoca", "--jobs", "1",
                              "--quiet"]),
        S("prepare_faceformer", ["fxh-data", "prepare", "--from", "faceformer", "ff", "-o", "dsff", "--source-fps",
                                 "60", "--fps", "30", "--jobs", "1", "--json"]),
        S("prepare_table", ["fxh-data", "prepare", "--from", "table", "mead/LIST.csv", "-o", "dstable", "--jobs",
                            "1", "--quiet"]),
        S("prepare_missing_source", ["fxh-data", "prepare", "corpus/nope.tgz", "-o", "dsx", "--quiet"]),
        S("prepare_foreign_out", ["fxh-data", "prepare", *ARCHIVES, "-o", "foreign", "--quiet"]),
        S("prepare_bad_recipe", ["fxh-data", "prepare", *ARCHIVES, "-o", "dsx", "--recipe", "nope"]),
        S("prepare_bad_fps", ["fxh-data", "prepare", *ARCHIVES, "-o", "dsx", "--fps", "7", "--quiet"]),
        S("prepare_bad_jobs", ["fxh-data", "prepare", *ARCHIVES, "-o", "dsx", "--jobs", "0"]),
        S("prepare_empty_folder", ["fxh-data", "prepare", "empty", "-o", "dsx", "--quiet"],
          lambda w: (w / "empty").mkdir()),
        S("prepare_empty_folder_json", ["fxh-data", "prepare", "empty", "-o", "dsx", "--quiet", "--json"]),
        S("prepare_bad_vertices", ["fxh-data", "prepare", *ARCHIVES, "-o", "dsx", "--vertices", "verts.json",
                                   "--quiet"], _write("verts.json", b"[0, 1, \"x\"]")),
        S("prepare_table_truncated", ["fxh-data", "prepare", "--from", "table", "mead2/LIST.csv", "-o", "dsx",
                                      "--quiet"], _then(_copy("mead", "mead2"), _truncate("mead2/LIST.csv"))),
        # validate
        S("validate_ok", ["fxh-data", "validate", "ds", "--jobs", "1"]),
        S("validate_json", ["fxh-data", "validate", "ds", "--jobs", "1", "--json"]),
        S("validate_damaged_shard", ["fxh-data", "validate", "ds_bad", "--jobs", "1", "--quiet"],
          _then(_copy("ds", "ds_bad"), _flip_shard_byte("ds_bad"))),
        S("validate_damaged_shard_json", ["fxh-data", "validate", "ds_bad", "--jobs", "1", "--json"]),
        S("validate_missing_shard", ["fxh-data", "validate", "ds_noshard", "--jobs", "1", "--quiet"],
          _then(_copy("ds", "ds_noshard"), _remove_shard("ds_noshard"))),
        S("validate_truncated_manifest", ["fxh-data", "validate", "ds_trunc", "--quiet"],
          _then(_copy("ds", "ds_trunc"), _truncate("ds_trunc/manifest.json"))),
        S("validate_unknown_key_top", ["fxh-data", "validate", "ds_key", "--quiet"],
          _then(_copy("ds", "ds_key"), _manifest_key("ds_key", "top"))),
        S("validate_unknown_key_sample", ["fxh-data", "validate", "ds_skey", "--quiet", "--json"],
          _then(_copy("ds", "ds_skey"), _manifest_key("ds_skey", "sample"))),
        S("validate_missing_folder", ["fxh-data", "validate", "nowhere"]),
        S("validate_not_a_dataset", ["fxh-data", "validate", "corpus"]),
        S("validate_vocaset", ["fxh-data", "validate", "dsvoca", "--quiet"]),
        S("validate_table", ["fxh-data", "validate", "dstable", "--quiet", "--json"]),
        # inspect
        S("inspect", ["fxh-data", "inspect", "ds"]),
        S("inspect_json", ["fxh-data", "inspect", "ds", "--json"]),
        S("inspect_vocaset_json", ["fxh-data", "inspect", "dsvoca", "--json"]),
        S("inspect_plot", ["fxh-data", "inspect", "ds", "--plot", "overview.png", "--quiet"]),
        S("inspect_plot_exists", ["fxh-data", "inspect", "ds", "--plot", "overview.png", "--quiet"]),
        S("inspect_not_a_dataset", ["fxh-data", "inspect", "corpus"]),
        S("inspect_truncated_manifest", ["fxh-data", "inspect", "ds_trunc", "--json"]),
        S("inspect_unknown_key", ["fxh-data", "inspect", "ds_key"]),
        # export
        S("export_faceformer", ["fxh-data", "export", "ds", "-o", "exp_ff", "--quiet"]),
        S("export_faceformer_again", ["fxh-data", "export", "ds", "-o", "exp_ff", "--quiet"]),
        S("export_codetalker_naming", ["fxh-data", "export", "ds", "-o", "exp_ct", "--naming", "codetalker",
                                      "--json"]),
        S("export_for_faceformer", ["fxh-data", "export", "ds", "-o", "exp_for_ff", "--for", "faceformer", "--quiet"]),
        S("export_for_codetalker", ["fxh-data", "export", "ds", "-o", "exp_for_ct", "--for", "codetalker", "--json"]),
        S("export_for_faceXhubert", ["fxh-data", "export", "ds", "-o", "exp_for_fxh", "--for", "faceXhubert",
                                     "--quiet"]),
        S("export_for_bad", ["fxh-data", "export", "ds", "-o", "exp_x", "--for", "nope"]),
        S("export_audio_aligned_pcm16", ["fxh-data", "export", "ds", "-o", "exp_al", "--audio", "aligned",
                                         "--wav-subtype", "PCM_16", "--quiet"]),
        S("export_vocaset_naming", ["fxh-data", "export", "dsvoca", "-o", "exp_voca", "--json"]),
        S("export_foreign_out", ["fxh-data", "export", "ds", "-o", "foreign", "--quiet"]),
        S("export_pc2", ["fxh-data", "export", "ds", "--format", "pc2", "--key", "F1_01", "-o", "F1_01.pc2"]),
        S("export_pc2_exists", ["fxh-data", "export", "ds", "--format", "pc2", "--key", "F1_01", "-o", "F1_01.pc2"]),
        S("export_pc2_force_json", ["fxh-data", "export", "ds", "--format", "pc2", "--key", "F1_01", "-o", "F1_01.pc2",
                                    "--force", "--json"]),
        S("export_mdd_suffix_added", ["fxh-data", "export", "ds", "--format", "mdd", "--key", "M4_41", "-o",
                                      "m4"]),
        S("export_obj", ["fxh-data", "export", "ds", "--format", "obj", "--key", "F3_39", "-o", "F3_39_obj",
                         "--json"]),
        S("export_ply", ["fxh-data", "export", "ds", "--format", "ply", "--key", "F3_39", "-o", "F3_39_ply"]),
        S("export_exr", ["fxh-data", "export", "ds", "--format", "exr", "--key", "F1_41", "-o", "F1_41_vat.exr"]),
        S("export_exr_float32_json", ["fxh-data", "export", "ds", "--format", "exr", "--key", "F1_41", "-o",
                                      "F1_41_vat32", "--float32", "--json"]),
        S("export_unknown_key", ["fxh-data", "export", "ds", "--format", "pc2", "--key", "Z9_99", "-o", "z.pc2"]),
        S("export_no_key", ["fxh-data", "export", "ds", "--format", "pc2", "-o", "z.pc2"]),
        S("export_bad_format", ["fxh-data", "export", "ds", "--format", "fbx", "-o", "z.fbx"]),
        S("export_npy_wrong_shape", ["fxh-data", "export", "ds", "--format", "mdd", "--npy", "bad.npy", "--subject",
                                     "F1", "-o", "bad.mdd"], _write("bad.npy", _npy((4, 7, 3)))),
        S("export_npy_missing", ["fxh-data", "export", "ds", "--format", "mdd", "--npy", "nope.npy", "--subject",
                                 "F1", "-o", "nope.mdd"]),
        S("export_npy_not_npy", ["fxh-data", "export", "ds", "--format", "pc2", "--npy", "notes.npy", "--subject",
                                 "F1", "-o", "n.pc2"], _write("notes.npy", b"this is not a numpy file\n")),
        S("export_damaged_shard", ["fxh-data", "export", "ds_bad", "-o", "exp_bad", "--quiet"]),
        # preview (pyrender, EGL: where it cannot render here, both installs should say so the same way)
        S("preview_key", ["fxh-data", "preview", "ds", "--key", "F1_01", "-o", "prev", "--size", "96", "--json"]),
        S("preview_exists", ["fxh-data", "preview", "ds", "--key", "F1_01", "-o", "prev.mp4", "--size", "96"]),
        S("preview_bad_size", ["fxh-data", "preview", "ds", "--key", "F1_01", "-o", "p2.mp4", "--size", "100"]),
        S("preview_nothing", ["fxh-data", "preview", "ds", "-o", "p3.mp4"]),
        # train
        S("train", ["fxh-train", "ds", "-o", "run", "--epochs", "1", *TINY]),
        S("train_json", ["fxh-train", "ds", "-o", "run_json", "--epochs", "1", "--json", *TINY]),
        S("train_foreign_out", ["fxh-train", "ds", "-o", "foreign", "--epochs", "1", *TINY]),
        S("train_existing_run_no_resume", ["fxh-train", "ds", "-o", "run", "--epochs", "1", *TINY]),
        S("train_resume_mismatch", ["fxh-train", "ds", "-o", "run", "--epochs", "2", "--resume",
                                    *[a if a != "16" else "8" for a in TINY]]),
        S("train_zero_epochs", ["fxh-train", "ds", "-o", "run_json", "--epochs", "0", "--resume", *TINY]),
        S("train_resume_same_epochs", ["fxh-train", "ds", "-o", "run_json", "--epochs", "1", "--resume", *TINY]),
        S("train_resume_continue", ["fxh-train", "ds", "-o", "run_json", "--epochs", "2", "--resume", "--json",
                                    *TINY]),
        S("train_resume_fewer_epochs", ["fxh-train", "ds", "-o", "run_json", "--epochs", "1", "--resume", *TINY]),
        S("train_resume_nothing", ["fxh-train", "ds", "-o", "run_none", "--epochs", "1", "--resume", *TINY]),
        S("train_bad_preset", ["fxh-train", "ds", "-o", "run_x", "--epochs", "1", *TINY[:-3], "--preset", "nope",
                               "--quiet"]),
        S("train_bad_freeze", ["fxh-train", "ds", "-o", "run_x", "--epochs", "1", *TINY, "--freeze", "layers:5"]),
        S("train_bad_epochs", ["fxh-train", "ds", "-o", "run_x", "--epochs", "-1", *TINY]),
        S("train_not_a_dataset", ["fxh-train", "corpus", "-o", "run_x", "--epochs", "1", *TINY]),
        S("train_truncated_manifest", ["fxh-train", "ds_trunc", "-o", "run_x", "--epochs", "1", *TINY]),
        S("train_missing_shard", ["fxh-train", "ds_noshard", "-o", "run_x", "--epochs", "1", *TINY]),
        # predict
        S("predict", ["fxh-predict", "run", "speech/speech.wav", "-o", "pred.npy", "--quiet"]),
        S("predict_exists", ["fxh-predict", "run", "speech/speech.wav", "-o", "pred.npy", "--quiet"]),
        S("predict_force_json", ["fxh-predict", "run", "speech/speech.wav", "-o", "pred.npy", "--force", "--json",
                                 "--subject", "M4", "--condition", "F3", "--emotion", "expressive"]),
        S("predict_frames_obj", ["fxh-predict", "run", "speech/speech.wav", "-o", "pred2.npy", "--frames", "obj",
                                 "--checkpoint", "last", "--quiet"]),
        S("predict_stream", ["fxh-predict", "run", "speech/speech.wav", "-o", "pred_stream.npy", "--stream",
                             "--chunk-s", "0.5", "--quiet"]),
        S("predict_stream_stdin", ["fxh-predict", "run", "-", "-o", "pred_stdin.npy", "--stream", "--quiet",
                                   "--json"]),
        S("predict_unknown_subject", ["fxh-predict", "run", "speech/speech.wav", "-o", "p.npy", "--subject", "Z9"]),
        S("predict_unknown_emotion", ["fxh-predict", "run", "speech/speech.wav", "-o", "p.npy", "--emotion", "angry"]),
        S("predict_missing_audio", ["fxh-predict", "run", "nope.wav", "-o", "p.npy"]),
        S("predict_not_audio", ["fxh-predict", "run", "notes.npy", "-o", "p.npy"]),
        S("predict_onto_audio", ["fxh-predict", "run", "speech/speech.wav", "-o", "speech/speech.wav", "--force"]),
        S("predict_not_a_run", ["fxh-predict", "corpus", "speech/speech.wav", "-o", "p.npy"]),
        S("predict_bad_chunk", ["fxh-predict", "run", "speech/speech.wav", "-o", "p.npy", "--stream", "--chunk-s",
                                "0"]),
        S("export_npy_prediction", ["fxh-data", "export", "ds", "--format", "pc2", "--npy", "pred.npy", "--subject",
                                    "M4", "-o", "pred.pc2", "--json"]),
        # eval
        S("eval", ["fxh-eval", "run", "ds", "--no-surface", "--quiet"]),
        S("eval_json_csv", ["fxh-eval", "run", "ds", "--split", "test-A", "--preset", "codetalker", "--checkpoint",
                            "last", "--json", "--csv", "scores.csv", "--no-surface", "--quiet"]),
        S("eval_csv_exists", ["fxh-eval", "run", "ds", "--csv", "scores.csv", "--no-surface", "--quiet"]),
        S("eval_bad_split", ["fxh-eval", "run", "ds", "--split", "test-Z", "--quiet"]),
        S("eval_not_a_run", ["fxh-eval", "corpus", "ds", "--quiet"]),
        S("eval_predictions", ["fxh-eval", "--predictions", "preds", "ds", "--units", "raw", "--split", "train",
                               "--no-surface", "--quiet"], _preds_folder("pred.npy", "preds")),
        S("eval_predictions_no_units", ["fxh-eval", "--predictions", "preds", "ds", "--quiet"]),
        S("eval_predictions_wrong_shape", ["fxh-eval", "--predictions", "badpreds", "ds", "--units", "raw",
                                           "--no-surface", "--quiet"],
          lambda w: (w / "badpreds").mkdir() or (w / "badpreds" / "F1_01.npy").write_bytes(_npy((3, 5, 3)))),
        S("eval_truncated_manifest", ["fxh-eval", "run", "ds_trunc", "--no-surface", "--quiet"]),
    ]


# ---- normalisation


_BAR = re.compile(r"\d+%\||\d+(?:\.\d+)?(?:it|s|frame|frames|B|kB|MB|shard|sample|step|file)/s|s/it|\[\d+:\d\d")
_TIMES = [
    (re.compile(r"\b\d+(?:\.\d+)?\s?(?:ms|s|min)\b(?![/]| at \d)"), "<TIME>"),  # "1.2 s", not "(1.2 s at 25 fps)"
    (re.compile(r"\b\d+:\d\d(?::\d\d)?\b"), "<CLOCK>"),
    (re.compile(r"\b\d{4}-\d\d-\d\d[T ]\d\d:\d\d(?::\d\d(?:\.\d+)?)?(?:Z|[+-]\d\d:?\d\d)?"), "<DATE>"),
    (re.compile(r"\b\d+(?:\.\d+)?\s?(?:sequences|samples|frames|steps)/s\b"), "<RATE>"),
]


class Normaliser:
    """Replaces the parts of an output that differ from run to run or install to install."""

    def __init__(self, work: Path, bin_dir: Path, version: str):
        tree = bin_dir.resolve().parent.parent
        self.paths = sorted({(str(work.resolve()), "<WORK>"), (str(work), "<WORK>"),
                             (str(tree), "<TREE>"), (str(bin_dir), "<BIN>")}, key=lambda p: -len(p[0]))
        self.version = version

    def text(self, s: str, timings: bool = True) -> str:
        for p, name in self.paths:
            s = s.replace(p, name)
        if self.version:
            s = s.replace(self.version, "<VERSION>")
        lines = []
        for line in re.split(r"\r\n|\n", s):
            parts = [p for p in line.split("\r") if not _BAR.search(p)]
            if parts or not line:
                lines.append(parts[-1] if parts else line)
        s = "\n".join(lines)
        if timings:
            for pattern, name in _TIMES:
                s = pattern.sub(name, s)
        return s

    def json_value(self, v):
        """A parsed JSON document with volatile keys' values replaced and paths normalised."""
        if isinstance(v, dict):
            return {k: "<VOLATILE>" if k in VOLATILE_KEYS else self.json_value(x) for k, x in v.items()}
        if isinstance(v, list):
            return [self.json_value(x) for x in v]
        if isinstance(v, str):
            return self.text(v, timings=False)
        return v

    def stream(self, s: str) -> str:
        """stdout or stderr: a JSON document normalised by key, else line by line."""
        stripped = s.strip()
        if stripped.startswith(("{", "[")):
            try:
                return json.dumps(self.json_value(json.loads(stripped)), indent=1, sort_keys=True) + "\n"
            except ValueError:
                pass
        return self.text(s)


# ---- running


def _snapshot(work: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for root, _dirs, files in os.walk(work):
        for f in files:
            p = os.path.join(root, f)
            st = os.lstat(p)
            out[os.path.relpath(p, work)] = (st.st_size, st.st_mtime_ns)
    return out


def _file_record(path: Path, norm: Normaliser) -> dict:
    data = path.read_bytes()
    rec = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    if path.suffix == ".tgz":  # the pid in the gzip header's name (see _canonical_gzip_names)
        canonical = re.sub(rb"\.\d+\.partial\x00", b".<PID>.partial\x00", data[:512], count=1) + data[512:]
        rec["normalised_sha256"] = hashlib.sha256(canonical).hexdigest()
    peak = data.find(b"PEAK", 12, 512)
    if path.suffix == ".wav" and peak > 0:  # libsndfile's PEAK chunk: version, then the time of writing
        rec["normalised_sha256"] = hashlib.sha256(data[:peak + 12] + bytes(4) + data[peak + 16:]).hexdigest()
    json_like = path.suffix == ".json" or path.name.startswith(".fxh-")  # the output folders' markers
    if (json_like or path.suffix in (".csv", ".txt", ".obj", ".ply", ".log", ".jsonl")) and len(data) <= TEXT_KEPT:
        try:
            text = data.decode()
        except UnicodeDecodeError:
            return rec
        if json_like:
            try:
                text = json.dumps(norm.json_value(json.loads(text)), indent=1, sort_keys=True)
            except ValueError:
                pass
        else:
            text = norm.text(text, timings=False)
        rec["normalised"] = text
        rec["normalised_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    return rec


def _name(path: str) -> str:
    """A written file's name with run-specific parts (a temporary suffix, a pid) made generic."""
    return re.sub(r"\.(?:tmp|part)[.\w-]*$", ".<TMP>", re.sub(r"\b\d{4,}\b", "<N>", path))


def run_all(bin_dir: Path, out: Path, only: set[str] | None) -> int:
    if out.exists() and not only:
        shutil.rmtree(out)
    work, records = out / "work", out / "records"
    work.mkdir(parents=True, exist_ok=True)
    records.mkdir(exist_ok=True)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "COLUMNS": "100", "LC_ALL": "C.UTF-8", "PYTHONHASHSEED": "0",
           "MPLCONFIGDIR": str(out / "mpl"), "XDG_CACHE_HOME": str(out / "cache"), "FXH_REMOTE_TIMEOUT": "10",
           "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    version = subprocess.run([str(bin_dir / "fxh-data"), "--version"], capture_output=True, text=True,
                             env=env).stdout.split()[-1:] or [""]
    norm = Normaliser(work, bin_dir, version[0])
    all_scenarios = scenarios()
    names = [s.name for s in all_scenarios]
    assert len(names) == len(set(names)), "two scenarios share a name"
    for i, sc in enumerate(all_scenarios):
        if only and sc.name not in only:
            continue
        if sc.setup:
            sc.setup(work)
        before = _snapshot(work)
        stdin = sc.stdin
        if sc.name == "predict_stream_stdin":
            stdin = (work / "speech" / "speech.wav").read_bytes()
        start = time.monotonic()
        try:
            r = subprocess.run([str(bin_dir / sc.argv[0]), *sc.argv[1:]], cwd=work, env={**env, **sc.env},
                               input=stdin, capture_output=True, timeout=TIMEOUT_S,
                               stdin=None if stdin is not None else subprocess.DEVNULL)
            rc, stdout, stderr = r.returncode, r.stdout.decode(errors="replace"), r.stderr.decode(errors="replace")
        except subprocess.TimeoutExpired as e:
            rc, stdout, stderr = "timeout", (e.stdout or b"").decode(errors="replace"), \
                (e.stderr or b"").decode(errors="replace")
        seconds = time.monotonic() - start
        after = _snapshot(work)
        files = {_name(p): _file_record(work / p, norm) for p in sorted(after) if before.get(p) != after[p]}
        removed = sorted(_name(p) for p in before if p not in after)
        rec = {"name": sc.name, "argv": sc.argv, "exit_status": rc, "stdout": norm.stream(stdout),
               "stderr": norm.stream(stderr), "files": files, "removed": removed}
        (records / f"{i:03d}_{sc.name}.json").write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
        print(f"{i:3d} {sc.name:38s} exit {rc!s:7s} {len(files):3d} files  {seconds:6.1f} s", flush=True)
    print(f"{len(all_scenarios) if not only else len(only)} scenarios; records in {records}")
    return 0


# ---- comparing


def _records(folder: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((folder / "records").glob("*.json")):
        rec = json.loads(p.read_text())
        out[rec["name"]] = rec
    return out


def _file_key(f: dict) -> str:
    return f.get("normalised_sha256", f["sha256"])


def compare(a: Path, b: Path) -> int:
    ra, rb = _records(a), _records(b)
    differing = 0
    for name in [*ra, *(n for n in rb if n not in ra)]:
        x, y = ra.get(name), rb.get(name)
        if x is None or y is None:
            print(f"== {name}: only in {a if y is None else b}")
            differing += 1
            continue
        lines = []
        if x["exit_status"] != y["exit_status"]:
            lines.append(f"  exit status: {x['exit_status']} → {y['exit_status']}")
        for stream in ("stdout", "stderr"):
            if x[stream] != y[stream]:
                diff = difflib.unified_diff(x[stream].splitlines(), y[stream].splitlines(), "A", "B", lineterm="",
                                            n=1)
                lines.append(f"  {stream}:")
                lines.extend("    " + d for d in list(diff)[2:])
        for f in sorted(set(x["files"]) | set(y["files"])):
            fx, fy = x["files"].get(f), y["files"].get(f)
            if fx is None or fy is None:
                lines.append(f"  file {f}: written only by {'B' if fx is None else 'A'}")
            elif _file_key(fx) != _file_key(fy):
                lines.append(f"  file {f}: differs ({fx['size']} → {fy['size']} bytes)")
                if "normalised" in fx and "normalised" in fy:
                    diff = difflib.unified_diff(fx["normalised"].splitlines(), fy["normalised"].splitlines(), "A",
                                                "B", lineterm="", n=1)
                    lines.extend("    " + d for d in list(diff)[2:40])
        if x["removed"] != y["removed"]:
            lines.append(f"  removed: {x['removed']} → {y['removed']}")
        if lines:
            differing += 1
            print(f"== {name} ({' '.join(x['argv'])})")
            print("\n".join(lines))
    print(f"{len(ra)} scenarios in A, {len(rb)} in B; {differing} differ")
    return 1 if differing else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--bin", type=Path, help="the venv's bin folder whose fxh-data, fxh-train, … to run")
    p.add_argument("--out", type=Path, help="folder for the records and the work folder (replaced)")
    p.add_argument("--only", nargs="+",
                   help="run only these, in --out's work folder (the earlier ones they need must have run)")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"), help="print how B's records differ from A's")
    args = p.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if not (args.bin and args.out):
        p.error("give --bin and --out, or --compare A B")
    return run_all(args.bin.absolute(), args.out.absolute(), set(args.only) if args.only else None)


if __name__ == "__main__":
    sys.exit(main())
