"""``fxh-data``: prepare, validate, inspect and synthesise face-animation datasets."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from fxh_cli.options import Parser, float_in, int_in
from fxh_cli.signals import Interrupted, raise_on_signals, report
from fxh_data.io.names import safe_text
from fxh_data.preview import MIN_PANEL

DESCRIPTION = ("Turn a speech-driven 3D face animation corpus (BIWI, VOCASET, the trainers' layout, mesh "
               "sequences) into checksummed training shards, prove them intact, and export, preview or "
               "synthesise data. Each command has its own --help, with examples.")
EPILOG = """\
the usual order:
  fxh-data synth corpus/ --subjects 4 --sentences 1-3,37-40,41-43,77-80 --seconds 2
  fxh-data prepare corpus/faces0*.tgz corpus/rest.tgz -o prepared/ --jobs 2
  fxh-data validate prepared/
  fxh-data inspect prepared/
  fxh-data export prepared/ -o faceformer/ --naming codetalker
  fxh-data preview prepared/ --key F2_41 -o F2_41.mp4
"""
PREPARE_EPILOG = """\
examples:
  fxh-data prepare corpus/faces0*.tgz corpus/rest.tgz -o prepared/ --jobs 2
  fxh-data prepare /data/BIWI/ -o prepared/ --recipe codetalker
  fxh-data prepare --from faceformer /data/FaceFormer/BIWI -o prepared/
  fxh-data prepare --from vocaset /data/VOCASET -o prepared_voca/     # 60 → 30 fps, FLAME .ply inside
  fxh-data prepare --from faceformer /data/FaceFormer/vocaset --source-fps 60 --fps 30 -o prepared_voca/
  fxh-data prepare corpus/*.tgz -o prepared/ --json --quiet   # the summary as JSON, for scripts
"""
VALIDATE_EPILOG = """\
examples:
  fxh-data validate prepared/            # exit 0 only when everything checks out
  fxh-data validate prepared/ --json --quiet
"""
INSPECT_EPILOG = """\
examples:
  fxh-data inspect prepared/
  fxh-data inspect prepared/ --json
  fxh-data inspect prepared/ --plot overview.png
"""
SYNTH_EPILOG = """\
examples:
  fxh-data synth corpus/ --subjects 4 --sentences 1-3,37-40,41-43,77-80 --seconds 2
  fxh-data synth big/ --subjects 14 --sentences 1-80 --seconds 6.5   # full BIWI scale (~6.5 s a sequence)
"""


MAX_FPS = 1000  # frame rates above this are no scan's
MAX_JOBS = 256


def _ranges(text: str) -> tuple[int, ...]:
    """Sentence ids such as '1-3,41-43': each within BIWI's 1–80."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-", 1)
                if int(b) < int(a):
                    raise argparse.ArgumentTypeError(f"{text!r}: the range {part} runs backwards; write {b}-{a}")
                out.extend(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of ids and ranges such as 1-3,41-43") from None
    if not out or not all(1 <= i <= 80 for i in out):
        raise argparse.ArgumentTypeError(f"{text!r}: sentence ids are 1–80 (41–80 are e01–e40)")
    return tuple(out)


def _subjects(text: str) -> tuple[str, ...]:
    from fxh_data.corpora.biwi import SUBJECTS

    if text.isdigit():
        n = int(text)
        if not 1 <= n <= len(SUBJECTS):
            raise argparse.ArgumentTypeError(f"between 1 and {len(SUBJECTS)} subjects")
        return SUBJECTS[:n]
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in names if s not in SUBJECTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown BIWI subject(s) {', '.join(unknown) or text!r}: "
                                         f"choose from {', '.join(SUBJECTS)}")
    return names


def os_error_line(exc: OSError) -> str:
    import errno

    where = exc.filename or "writing"
    hint = ""
    if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        hint = "; no file under a final name is partial: free space and rerun the same command to resume"
    return f"{where}: {exc.strerror or exc}{hint}"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="fxh-data", description=DESCRIPTION, epilog=EPILOG)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    pr = sub.add_parser("prepare", help="corpus (archives and/or folders) → verified shards",
                        epilog=PREPARE_EPILOG,
                        description="Read a corpus — BIWI as distributed (faces0N.tgz, rest.tgz, scans0N.tgz or their "
                                    "extracted folders, in any mix), or with --from VOCASET, the trainers' layout or "
                                    "folders of mesh sequences — and write normalised, audio-aligned shards "
                                    "with a manifest. Interrupted runs resume; the output is the same for any input "
                                    "order and --jobs.")
    pr.add_argument("sources", nargs="+", metavar="SOURCE", help="archive (.tgz, .tar.gz, .tar) or folder")
    pr.add_argument("-o", "--out", required=True, metavar="DIR",
                    help="output folder: new, empty or an fxh dataset (any other folder is refused)")
    from fxh_data.corpora import corpora

    layouts = corpora()
    pr.add_argument("--from", dest="corpus", default="biwi", choices=list(layouts), metavar="CORPUS",
                    help="corpus layout: " + "; ".join(f"{name}: {c.layout}" for name, c in layouts.items())
                         + " (third-party corpora register through the entry point group fxh.corpora)")
    pr.add_argument("--fps", type=int_in(1, MAX_FPS), metavar="FPS",
                    help="output frame rate in frames per second, a divisor of the source rate: every k-th frame "
                         "is kept (default: the corpus' — "
                         + ", ".join(f"{name} {c.default_fps}" for name, c in layouts.items()) + ")")
    pr.add_argument("--source-fps", type=int_in(1, MAX_FPS), metavar="FPS",
                    help="the rate the scans are stored at, frames per second (default: the corpus' — "
                         + ", ".join(f"{name} {c.source_fps}" for name, c in layouts.items())
                         + "; FaceFormer's VOCASET layout stores 60)")
    pr.add_argument("--recipe", default="faceXhubert", choices=["faceXhubert", "isotropic", "codetalker"],
                    help="normalisation recipe, per subject from its template")
    pr.add_argument("--float16", action="store_true",
                    help="store float16 offsets from the normalised template (half the size; max error reported)")
    pr.add_argument("--tolerance", type=float_in(0, 3600), default=0.2, metavar="SECONDS",
                    help="largest audio/scan duration mismatch accepted, in seconds")
    pr.add_argument("--allow-misaligned", action="store_true", help="write sequences beyond the tolerance too")
    pr.add_argument("--shard-mb", type=float_in(0, 10**6, lo_open=True), default=512, metavar="MB",
                    help="largest shard size, in MB (10^6 bytes)")
    pr.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=os.cpu_count() or 1, metavar="N",
                    help="worker processes (default: all cores)")
    pr.add_argument("--force", action="store_true",
                    help="rebuild a dataset folder made by another command (the sources are checked first)")
    pr.add_argument("--json", action="store_true", help="print the summary as one JSON object (no progress bars)")
    pr.add_argument("--quiet", action="store_true", help="no progress bars")

    va = sub.add_parser("validate", help="prove a prepared dataset is complete and uncorrupted", epilog=VALIDATE_EPILOG,
                        description="Check the schema, every checksum, the tar structure, shapes, dtypes, values, "
                                    "counts and splits. Exit status 0 only when everything passes, 1 otherwise.")
    va.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    va.add_argument("--json", action="store_true", help="print the report as one JSON object (no progress bar)")
    va.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=os.cpu_count() or 1, metavar="N",
                    help="shards checked at once (default: all cores)")
    va.add_argument("--quiet", action="store_true", help="no progress bar")

    ins = sub.add_parser("inspect", help="counts, durations and frames per subject and split; skipped inputs",
                         epilog=INSPECT_EPILOG,
                         description="Summarise a prepared dataset from its manifest: samples, frames and seconds per "
                                     "subject and per split of every preset, vertex count, recipe, shards, and the "
                                     "inputs skipped with their reasons. Reads no shard, unless --plot.")
    ins.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    ins.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ins.add_argument("--plot", metavar="OUT.png",
                     help="also draw durations per subject, frame counts, audio/scan mismatch and displacement per "
                          "region into a PNG (reads every shard)")
    ins.add_argument("--force", action="store_true", help="replace an existing --plot file")
    ins.add_argument("--quiet", action="store_true", help="no progress bar (--plot reads every shard)")

    ex = sub.add_parser("export", help="write a dataset in the layout other trainers read, or a sequence as a "
                                       "point cache (PC2/MDD) with its rest mesh",
                        description="faceformer: the wav/ + vertices_npy/ + templates.pkl layout that FaceFormer, "
                                    "CodeTalker, SelfTalk, FaceXHuBERT and FaceDiffuser load. pc2/mdd: one sequence "
                                    "(--key) or a prediction (--npy) in raw units, with the template as OBJ beside it.",
                        epilog="examples:\n  fxh-data export prepared/ -o faceformer/ --naming codetalker\n"
                               "  fxh-data export prepared/ --format pc2 --key F2_41 -o F2_41.pc2\n"
                               "  fxh-data export prepared/ --format mdd --npy pred.npy --subject F2 -o pred.mdd\n"
                               "  fxh-data export prepared/ --format ply --key F2_41 -o F2_41_frames/\n"
                               "  fxh-data export prepared/ --format exr --key F2_41 -o F2_41_vat.exr")
    ex.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    ex.add_argument("-o", "--out", required=True, metavar="OUT",
                    help="faceformer, obj, ply: a folder (new, empty or fxh's own); pc2, mdd, exr: the file to write "
                         "(.pc2, .mdd or .exr appended if missing; the rest mesh and companions beside it)")
    ex.add_argument("--format", default="faceformer", choices=["faceformer", "pc2", "mdd", "obj", "ply", "exr"],
                    help="faceformer: the trainers' layout of the whole dataset; the others one sequence: pc2/mdd "
                         "point cache, obj/ply one mesh per frame, exr vertex animation texture")
    ex.add_argument("--float32", action="store_true", help="exr: float pixels instead of half")
    ex.add_argument("--key", help="pc2/mdd/obj/ply: the sample to export")
    ex.add_argument("--npy", metavar="PRED.npy",
                    help="pc2/mdd/obj/ply: a (T, V, 3) raw-unit prediction (fxh-predict's output) instead")
    ex.add_argument("--subject", help="with --npy: whose template is the rest mesh")
    ex.add_argument("--naming", default=None, choices=["faceXhubert", "codetalker", "vocaset"],
                    help="faceformer: file names F1_41 (faceXhubert; the default), F2_e01 (codetalker: emotional "
                         "sequences only) or "
                         "FaceTalk_…_sentence01 (vocaset; the default for VOCASET data)")
    ex.add_argument("--wav-subtype", default="FLOAT", choices=["FLOAT", "PCM_24", "PCM_16"],
                    help="faceformer: sample format of wav/: FLOAT is the shard's samples exactly; PCM_24/PCM_16 "
                         "(for tools that read only PCM, like Python's wave) round to 24/16 bits")
    ex.add_argument("--force", action="store_true", help="pc2/mdd/exr: replace existing output files")
    ex.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    ex.add_argument("--quiet", action="store_true", help="no progress bar")

    pv = sub.add_parser("preview", help="render a sample and/or a prediction to an MP4 with audio and a PNG "
                                        "contact sheet (headless, CPU)",
                        description="Ground truth (--key), prediction (--npy) or both side by side with a per-vertex "
                                    "error colour map, with the sample's audio (or --audio), rendered offscreen with "
                                    "pyrender (EGL); H.264 + AAC by imageio-ffmpeg's ffmpeg. The contact sheet "
                                    "(OUT.png) holds 8 frames spread over the sequence.",
                        epilog="examples:\n  fxh-data preview prepared/ --key F2_41 -o F2_41.mp4\n"
                               "  fxh-data preview prepared/ --key F2_41 --npy pred_F2_41.npy -o compare.mp4\n"
                               "  fxh-data preview prepared/ --npy speech.npy --subject F2 --audio speech.wav "
                               "-o speech.mp4")
    pv.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    pv.add_argument("-o", "--out", required=True, metavar="OUT.mp4",
                    help="the video to write (.mp4 added if missing); the contact sheet goes to OUT.png")
    pv.add_argument("--key", help="the sample to show (its audio is used)")
    pv.add_argument("--npy", metavar="PRED.npy", help="a (T, V, 3) raw-unit prediction (fxh-predict's output)")
    pv.add_argument("--subject", help="whose template frames the camera (default: the sample's, else the first)")
    pv.add_argument("--audio", metavar="FILE", help="a wav/flac to mux instead of the sample's audio")
    pv.add_argument("--size", type=int_in(MIN_PANEL, 4096), default=384, metavar="PIXELS",
                    help="width and height of one square panel in pixels, a multiple of 16, at least 96")
    pv.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    pv.add_argument("--force", action="store_true", help="replace an existing OUT.mp4 / OUT.png")
    pv.add_argument("--quiet", action="store_true", help="no progress bar")

    sy = sub.add_parser("synth", help="write a synthetic BIWI-format corpus (clearly labelled synthetic)",
                        epilog=SYNTH_EPILOG,
                        description="Archives in BIWI's distributed layout built on the real BIWI topology, with lip "
                                    "motion driven by a real speech recording, for demos, tests and benchmarks.")
    sy.add_argument("out", metavar="DIR", help="output folder: new, empty or a synthetic corpus of fxh's")
    sy.add_argument("--subjects", type=_subjects, default="14", metavar="N|LIST",
                    help="a count (the first N of F1–F8, M1–M6) or a list such as F1,M2")
    sy.add_argument("--sentences", type=_ranges, default="1-80", metavar="IDS",
                    help="sentence ids 1–80 (41–80 are the emotional e01–e40), e.g. 1-3,41-43")
    sy.add_argument("--seconds", type=float_in(0, 60, lo_open=True), default=4.0, metavar="SECONDS",
                    help="mean sequence duration in seconds, at most 60 (BIWI's: about 6.5)")
    sy.add_argument("--seed", type=int, default=0, help="random seed: the same seed and options give the same bytes")
    sy.add_argument("--no-gaps", action="store_true", help="do not reproduce BIWI's missing sequences")
    sy.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    sy.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _print_prepare(m: dict, out: str, seconds: float, kept: bool = True) -> None:
    c = m["counts"]
    size = sum(sh["size"] for sh in m["shards"])
    label = " [SYNTHETIC corpus]" if m["synthetic"] else ""
    print(f"{'prepared' if kept else 'not prepared'} {out}{label}: {c['written']} of {c['input_sequences']} "
          f"sequences written, {c['skipped']} skipped; {len(m['shards'])} shard(s), {size / 1e6:.1f} MB, "
          f"{sum(s['frames'] for s in m['samples'])} frames at {m['fps']} fps, recipe {m['normalisation']['recipe']}, "
          f"{seconds:.1f} s")
    if m["float16_max_error"] is not None:
        print(f"float16 offsets: max error {m['float16_max_error']:.3g} normalised units")
    for s in m["skipped"]:
        print(safe_text(f"  skipped {s['key']}: {s['reason']}: {s['message']} [{s['source']}]"))
    for r in m["rejected"][:20]:
        print(safe_text(f"  not used {r['source']}: {r['reason']}: {r['message']}"))
    if len(m["rejected"]) > 20:
        print(f"  … and {len(m['rejected']) - 20} more entries not used (see manifest.json 'rejected')")
    if kept:
        print(f"next: fxh-data validate {out}")


def _print_inspect(s: dict) -> None:
    t = s["total"]
    print(f"{'SYNTHETIC ' if s['synthetic'] else ''}{s['corpus']} dataset: {t['samples']} samples, "
          f"{t['frames']} frames ({t['seconds'] / 60:.1f} min at {s['fps']} fps), {s['vertices']} vertices, "
          f"recipe {s['recipe']}, {s['vertex_encoding']}, {t['shards']} shard(s), {t['bytes'] / 1e6:.1f} MB")
    w = max([10] + [len(n) + 2 for n in s["subjects"]])  # VOCASET's names are 24 characters
    print(f"\n{'subject':<{w}}{'samples':>8}{'frames':>9}{'seconds':>10}")
    for name, v in s["subjects"].items():
        print(f"{name:<{w}}{v['samples']:>8}{v['frames']:>9}{v['seconds']:>10.1f}")
    print("\nemotions: " + ", ".join(f"{label} {n}" for label, n in s["emotions"].items())
          + ("; intensities: " + ", ".join(f"{i} {n}" for i, n in s["intensities"].items())
             if s["intensities"] else ""))
    for preset, parts in s["splits"].items():
        mark = " (default)" if preset == s["default_split"] else ""
        print(f"\nsplits {preset}{mark}")
        for name, v in parts.items():
            print(f"  {name:<8}{v['samples']:>8}{v['frames']:>9}{v['seconds']:>10.1f}")
    print(f"\nskipped: {s['counts']['skipped']}" + "".join(f"  {r}: {n}" for r, n in s["skipped_by_reason"].items()))
    for sk in s["skipped"]:
        print(safe_text(f"  {sk['key']}: {sk['reason']}: {sk['message']}"))


def _sequences(ds, args: argparse.Namespace):
    """(subject, sample or None, ground truth or None, prediction or None) from --key / --npy /
    --subject; frames (T, V, 3) raw units."""
    sample = gt = pred = None
    subject = args.subject
    if args.key:
        if args.key not in ds:
            raise ValueError(f"no sample {args.key!r} in {args.dataset}")
        sample = ds[args.key]
        subject = subject or sample.subject
        gt = ds.to_raw(sample.subject, sample.vertices, sample.framestats)
    if args.npy:
        from fxh_data.predictions import check_values, read_prediction

        pred = read_prediction(args.npy)
        if pred.ndim != 3 or pred.shape[1:] != (ds.manifest["vertices"], 3):
            raise ValueError(f"{args.npy}: shape {pred.shape}, expected (T, {ds.manifest['vertices']}, 3)")
        check_values(args.npy, pred)
        if gt is not None and len(pred) != len(gt):
            raise ValueError(f"{args.npy}: {len(pred)} frames, but {args.key} has {len(gt)}")
    subject = subject or ds.subjects[0]
    if subject not in ds.subjects:
        raise ValueError(f"no template for subject {subject!r}")
    return subject, sample, gt, pred


def _file_named(out: str, extension: str) -> str:
    """``-o`` with ``.extension`` appended where it is missing; a folder is refused (a file is
    written, not something beside the folder)."""
    if os.path.isdir(out):
        raise ValueError(f"{out}: is a folder; -o names the file to write (.{extension} is appended if missing)")
    return out if out.lower().endswith(f".{extension}") else f"{out}.{extension}"


def _check_outputs(args: argparse.Namespace, ds, *paths: str) -> None:
    """Each output file is new (or --force), outside the dataset's folder and none of --npy and
    --audio."""
    from fxh_data.io.outdir import check_new_file

    inputs = (ds.folder, args.npy or "", getattr(args, "audio", None) or "")
    for path in paths:
        check_new_file(path, args.force, inputs)


def _export_sequence(args: argparse.Namespace) -> int:
    """One sequence as a point cache + rest mesh, or as one mesh file per frame."""
    from fxh_data.animation import blender_import, corpus_space, write_cache, write_mesh_frames
    from fxh_data.io.mesh import write_obj
    from fxh_data.reader import PreparedDataset

    ds = PreparedDataset(args.dataset)
    if bool(args.key) == bool(args.npy):
        raise ValueError("give exactly one of --key (a sample) or --npy (a prediction)")
    subject, _, gt, pred = _sequences(ds, args)
    frames = gt if pred is None else pred
    if args.format == "exr":
        from fxh_data.vat import write_vat

        out = _file_named(args.out, "exr")
        _check_outputs(args, ds, out, out[:-4] + ".json", out[:-4] + ".glb")
        meta = write_vat(out, frames, ds.template(subject, raw=True), ds.faces, ds.manifest["fps"],
                         half=not args.float32, space=corpus_space(ds.manifest["corpus"]))
        stem = out[:-4]
        _report(args, {"format": "exr", "texture": out, "sidecar": f"{stem}.json", "mesh": f"{stem}.glb", **meta},
                f"wrote {out} ({meta['width']}x{meta['height']} {meta['pixel_type']}, {meta['frames']} frames, "
                f"{meta['rows_per_frame']} rows a frame, offsets in {meta['units']}), {stem}.json and the companion "
                f"mesh {stem}.glb ({meta['units']}; axes {meta['axes']})")
        return 0
    if args.format in ("obj", "ply"):
        paths = write_mesh_frames(frames, ds.faces, args.out, args.format)
        _report(args, {"format": args.format, "folder": args.out, "frames": len(paths), "files": paths},
                f"wrote {len(paths)} .{args.format} frames (raw units) to {args.out}")
        return 0
    out = _file_named(args.out, args.format)
    obj = out[: -len(args.format) - 1] + ".obj"
    _check_outputs(args, ds, out, obj)
    write_cache(out, frames, ds.manifest["fps"])
    write_obj(obj, ds.template(subject, raw=True), ds.faces)
    blender = blender_import(corpus_space(ds.manifest["corpus"]))
    _report(args, {"format": args.format, "cache": out, "rest_mesh": obj, "frames": len(frames),
                   "fps": ds.manifest["fps"], "points": frames.shape[1], "blender": blender},
            f"wrote {out} ({len(frames)} frames at {ds.manifest['fps']} fps, {frames.shape[1]} points, raw units) "
            f"and its rest mesh {obj}; in Blender: import the OBJ with Forward Axis {blender['forward']}, Up Axis "
            f"{blender['up']}, add a Mesh Cache modifier with Frame Start {blender['frame_start']}, "
            f"set the scene to {ds.manifest['fps']} fps")
    return 0


def _report(args: argparse.Namespace, written: dict, line: str) -> None:
    """What a command wrote: as one JSON object with --json, else the line."""
    print(json.dumps(written, indent=1) if args.json else line)


def _preview(args: argparse.Namespace) -> int:
    import numpy as np

    from fxh_data.align import samples_for
    from fxh_data.animation import unit_name
    from fxh_data.io.audio import decode_audio
    from fxh_data.preview import make_panels, write_preview
    from fxh_data.reader import PreparedDataset

    ds = PreparedDataset(args.dataset)
    if not (args.key or args.npy):
        raise ValueError("give --key (a sample), --npy (a prediction) or both (side by side, with the error)")
    subject, sample, gt, pred = _sequences(ds, args)
    fps = ds.manifest["fps"]
    unit = unit_name(ds.manifest["corpus"])
    panels = make_panels(gt, pred, unit)
    n = len(panels[0].frames)
    audio = None
    if args.audio:
        if not os.path.isfile(args.audio):
            raise ValueError(f"{args.audio}: no such recording (a wav or flac file)")
        with open(args.audio, "rb") as f:
            audio = decode_audio(f.read(), args.audio)[0]
    elif sample is not None:
        audio = np.asarray(sample.audio)
    if audio is not None:
        audio = np.pad(audio, (0, max(0, samples_for(n, fps) - len(audio))))[:samples_for(n, fps)]
    out = _file_named(args.out, "mp4")
    sheet = out[:-4] + ".png"
    _check_outputs(args, ds, out, sheet)
    r = write_preview(out, panels, ds.faces, ds.template(subject, raw=True), fps, audio, size=args.size,
                      sheet=sheet, progress=not (args.quiet or args.json))
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        err = f"; error colour scale 0–{r['error_max']:.3g} {unit}" if "error_max" in r else ""
        print(f"wrote {out} ({r['frames']} frames at {fps} fps, {r['seconds']:.2f} s, {r['size'][0]}x{r['size'][1]}, "
              f"{' | '.join(r['panels'])}, {'with' if r['audio'] else 'no'} audio{err}) and the contact sheet {sheet}")
    return 0


_RESUME_HINTS = {"prepare": "rerun the same command to resume", "export": "rerun the same command to finish"}


def main(argv: list[str] | None = None) -> int:
    from fxh_data.errors import DatasetError, InputError
    from fxh_data.extras import missing_extra

    args = build_parser().parse_args(argv)
    raise_on_signals()
    try:
        return _run(args)
    except ModuleNotFoundError as exc:  # an optional dependency: name the extra that brings it
        line = missing_extra(exc, prefer="preview")  # matplotlib: fxh-data's commands never need the model extra
        if line is None:
            raise
        print(f"fxh-data {args.command}: error: {line}", file=sys.stderr)
        return 2
    except (InputError, DatasetError, ValueError) as exc:
        print(f"fxh-data {args.command}: error: {safe_text(str(exc))}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`| head`): not an error worth a message
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:  # disk full, file too large, permissions: the system's word, on one line
        print(f"fxh-data {args.command}: error: {safe_text(os_error_line(exc))}", file=sys.stderr)
        return 1
    except Interrupted as exc:
        return report(f"fxh-data {args.command}", exc, _RESUME_HINTS.get(args.command, ""))


def _run(args: argparse.Namespace) -> int:
    if args.command == "prepare":
        from fxh_data.prepare import PrepareOptions, prepare

        opts = PrepareOptions(corpus=args.corpus, fps=args.fps, source_fps=args.source_fps, recipe=args.recipe,
                              vertex_dtype="float16" if args.float16 else "float32", tolerance_s=args.tolerance,
                              allow_misaligned=args.allow_misaligned, shard_bytes=int(args.shard_mb * 1e6),
                              jobs=args.jobs, force=args.force, progress=not (args.quiet or args.json))
        start = time.perf_counter()
        result = prepare(args.sources, args.out, opts)
        m = result.manifest
        if result.up_to_date:
            if args.json:
                from fxh_data.summary import summarise

                print(json.dumps({**summarise(m), "up_to_date": True}, indent=1))
            else:
                print(f"{args.out}: up to date (made by this same command from unchanged inputs; nothing "
                      "rewritten; --force rebuilds it)")
            return 0
        if not m["samples"]:
            from fxh_data.corpora import get_corpus

            kinds = get_corpus(args.corpus).layout
            first = (m["skipped"] or m["rejected"] or [None])[0]
            cause = f" (first: {first['source']}: {first['message']})" if first else ""
            error = (f"no sequence could be written from {' '.join(args.sources)}: {m['counts']['input_sequences']} "
                     f"found, {m['counts']['skipped']} skipped{cause}; expected {kinds}; "
                     f"nothing was kept in {args.out}")
            print(safe_text(f"fxh-data prepare: error: {error}"), file=sys.stderr)
            if args.json:
                print(json.dumps({"ok": False, "error": error, **{k: m[k] for k in ("counts", "skipped", "rejected",
                                                                                    "ignored")}}, indent=1))
            else:
                _print_prepare(m, args.out, time.perf_counter() - start, kept=False)
            return 1
        if args.json:
            from fxh_data.summary import summarise

            print(json.dumps(summarise(m), indent=1))
        else:
            _print_prepare(m, args.out, time.perf_counter() - start)
        return 0
    if args.command == "validate":
        from fxh_data.progress import bar
        from fxh_data.validate import validate

        total = sum(os.path.getsize(os.path.join(args.dataset, n)) for n in os.listdir(args.dataset)
                    if n.startswith("shard-")) if os.path.isdir(args.dataset) else 0
        with bar(total=total, unit="B", unit_scale=True, desc="validate", disable=args.quiet or args.json) as b:
            rep = validate(args.dataset, args.jobs, b.update)
        if args.json:
            print(json.dumps(rep.to_json(), indent=1))
        elif rep.ok:
            c = rep.checked
            print(f"OK {args.dataset}: {c['samples']} samples in {c['shards']} shard(s), {c['bytes'] / 1e6:.1f} MB "
                  "checked (schema, sha256, tar index, shapes, dtypes, values, splits)")
        else:
            for e in rep.errors:
                print(safe_text(f"FAIL {e}"))
            print(f"{args.dataset}: {len(rep.errors)} problem(s)")
        return 0 if rep.ok else 1
    if args.command == "inspect":
        from fxh_data.manifest import load_manifest
        from fxh_data.summary import summarise

        s = summarise(load_manifest(args.dataset))
        if args.plot:
            from fxh_data.io.outdir import check_new_file
            from fxh_data.plots import write_plot
            from fxh_data.progress import bar

            check_new_file(args.plot, args.force, inputs=(args.dataset,), option="--plot")  # before the bar starts
            with bar(total=s["total"]["frames"], unit="frame", desc="plot", disable=args.json or args.quiet) as b:
                write_plot(args.dataset, args.plot, args.force, b.update)
            s = {**s, "plot": args.plot}
        print(json.dumps(s, indent=1)) if args.json else _print_inspect(s)
        if args.plot and not args.json:
            print(f"\nwrote {args.plot}: durations per subject, frames per sample, audio/scan mismatch, displacement "
                  "per region")
        return 0
    if args.command == "preview":
        return _preview(args)
    if args.command == "export" and args.format != "faceformer":
        return _export_sequence(args)
    if args.command == "export":
        from fxh_data.export import export_faceformer

        r = export_faceformer(args.dataset, args.out, args.naming, progress=not (args.quiet or args.json),
                              wav_subtype=args.wav_subtype)
        clipped = f"; {r['clipped_samples']} audio samples clipped to full scale" if r["clipped_samples"] else ""
        _report(args, {"format": args.format, **r},
                f"exported {r['sequences']} sequences of {r['subjects']} subjects to {r['out']} "
                f"({args.format} layout, {r['naming']} names, {r['fps']} fps, {r['wav_subtype']} wavs): wav/, "
                f"vertices_npy/, templates.pkl, templates/, regions/{clipped}")
        return 0
    if args.command == "synth":
        from fxh_data.synth import SynthOptions, synth

        summary = synth(args.out, SynthOptions(subjects=args.subjects, sentences=args.sentences, seconds=args.seconds,
                                               seed=args.seed, gaps=not args.no_gaps),
                        progress=not (args.quiet or args.json))
        _report(args, {"out": args.out, **summary},
                f"SYNTHETIC BIWI-format corpus in {args.out}: {', '.join(summary['archives'])}; "
                f"{summary['sequences']} sequences, {summary['frames']} frames, {summary['bytes'] / 1e6:.1f} MB; "
                + (f"{len(summary['missing_scans'])} scans left out as in BIWI "
                   f"({', '.join(summary['missing_scans'][:6])}{'…' if len(summary['missing_scans']) > 6 else ''})"
                   if summary["missing_scans"] else "no scans left out"))
        return 0
    raise AssertionError(args.command)  # argparse rejects unknown commands before this


if __name__ == "__main__":
    sys.exit(main())
