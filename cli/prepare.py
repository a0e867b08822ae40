"""``fxh-data prepare``: a corpus (archives and/or folders) → verified shards."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING

from fxh_cli.options import ALL_CORES, float_in, int_in
from fxh_data.io.names import safe_text
from fxh_data.progress import MAX_JOBS

if TYPE_CHECKING:
    from fxh_data.dataset.records import Manifest

EPILOG = """\
examples:
  fxh-data prepare corpus/faces0*.tgz corpus/rest.tgz -o prepared/ --jobs 2
  fxh-data prepare /data/BIWI/ -o prepared/ --recipe codetalker
  fxh-data prepare --from faceformer /data/FaceFormer/BIWI -o prepared/
  fxh-data prepare --from vocaset /data/VOCASET -o prepared_voca/     # 60 → 30 fps, FLAME .ply inside
  fxh-data prepare --from faceformer /data/FaceFormer/vocaset --source-fps 60 --fps 30 -o prepared_voca/
  fxh-data prepare corpus/*.tgz -o prepared/ --json --quiet   # the summary as JSON, for scripts
  fxh-data prepare --from table ict.csv -o prepared_ict/ --units cm --up +y --front +z --recipe codetalker
"""
RESUME_HINT = "rerun the same command to resume"
MB = 10**6  # --shard-mb's unit, bytes


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.corpora import corpora
    from fxh_data.prepare.normalize import RECIPES
    from fxh_data.prepare.options import MAX_FPS, MAX_SHARD_BYTES, MAX_TOLERANCE_S, PrepareOptions
    from fxh_data.prepare.subset import REGION_INDEXING

    pr = subparsers.add_parser("prepare", help="corpus (archives and/or folders) → verified shards", epilog=EPILOG,
                               description="Read a corpus — BIWI as distributed (faces0N.tgz, rest.tgz, scans0N.tgz or "
                                           "their extracted folders, in any mix) by default, or any layout --from "
                                           "names (each listed below) — and write audio-aligned shards with a "
                                           "manifest: vertices normalised per subject, blendshape weights and FLAME "
                                           "parameters as read, matched by channel name. Interrupted runs resume; the "
                                           "output is the same for any input order and --jobs.")
    pr.add_argument("sources", nargs="+", metavar="SOURCE", help="archive (.tgz, .tar.gz, .tar) or folder")
    pr.add_argument("-o", "--out", required=True, metavar="DIR",
                    help="output folder: new, empty or an fxh dataset (any other folder is refused)")
    layouts = corpora()
    pr.add_argument("--from", dest="corpus", default=PrepareOptions.corpus, choices=list(layouts), metavar="CORPUS",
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
    pr.add_argument("--recipe", default=PrepareOptions.recipe, choices=list(RECIPES),
                    help="normalisation recipe, per subject from its template (vertices only: weights and "
                         "parameters are stored as read, recipe none)")
    pr.add_argument("--float16", action="store_true",
                    help="store float16 offsets from the normalised template (half the size; max error reported)")
    pr.add_argument("--tolerance", type=float_in(0, MAX_TOLERANCE_S), default=PrepareOptions.tolerance_s,
                    metavar="SECONDS", help="largest audio/scan duration mismatch accepted, in seconds")
    pr.add_argument("--allow-misaligned", action="store_true", help="write sequences beyond the tolerance too")
    pr.add_argument("--shard-mb", type=float_in(0, MAX_SHARD_BYTES / MB, lo_open=True),
                    default=PrepareOptions.shard_bytes // MB, metavar="MB",
                    help="largest shard size, in MB (10^6 bytes)")
    pr.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=min(ALL_CORES, MAX_JOBS), metavar="N",
                    help="worker processes (default: all cores)")
    pr.add_argument("--force", action="store_true",
                    help="rebuild a dataset folder made by another command (the sources are checked first)")
    pr.add_argument("--json", action="store_true", help="print the summary as one JSON object (no progress bars)")
    pr.add_argument("--quiet", action="store_true", help="no progress bars")
    from fxh_data.corpora import UNIT_METRES

    known = "; ".join(f"{name} {c.space.unit}, up {c.space.up}, front {c.space.front}"
                      for name, c in layouts.items() if c.space is not None)
    pr.add_argument("--units", choices=list(UNIT_METRES),
                    help=f"the raw coordinates' unit, for the whole corpus (default: the corpus' — {known}; else "
                         "not declared, or unitless where --up/--front are given); a table's units column overrides")
    pr.add_argument("--up", metavar="AXIS",
                    help="the raw axis from chin to forehead, e.g. +y, or --up=-z (a value starting with - takes "
                         "the =; default: the corpus', else +y where --units or --front is given); a table's up "
                         "column overrides")
    pr.add_argument("--front", metavar="AXIS",
                    help="the raw axis the face looks along, e.g. +z, or --front=-z (default: the corpus', else +z "
                         "where --units or --up is given); a table's front column overrides. The codetalker recipe "
                         "rotates the declared axes to +y up, +z front (BIWI and undeclared axes: π about x)")
    pr.add_argument("--vertices", metavar="FILE",
                    help="keep only these vertices of every mesh (e.g. the face of a whole head): a JSON list of "
                         "0-based indices or of true/false (a mask, one per vertex), or a text of indices separated by "
                         "spaces or commas, or of 0s and 1s; kept in mesh order, faces with all three vertices kept "
                         "re-indexed, statistics computed on them; recorded in the manifest with its sha256")
    pr.add_argument("--regions", metavar="DIR",
                    help="lve.txt and fdd.txt (lip and upper-face vertex indices, as BIWI's are shipped) for this "
                         "topology, recorded in the dataset: fxh-eval then computes LVE and FDD on them")
    pr.add_argument("--regions-indexing", choices=REGION_INDEXING, default=PrepareOptions.regions_indexing,
                    help="what --regions' indices number: the whole mesh's vertices (full, mapped into a --vertices "
                         "subset) or the kept vertices in mesh order (subset)")


def run(args: argparse.Namespace) -> int:
    from fxh_data.dataset.summary import summarise
    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    opts = PrepareOptions(corpus=args.corpus, fps=args.fps, source_fps=args.source_fps, recipe=args.recipe,
                          vertex_dtype="float16" if args.float16 else "float32", tolerance_s=args.tolerance,
                          allow_misaligned=args.allow_misaligned, shard_bytes=max(1, int(args.shard_mb * MB)),
                          jobs=args.jobs, force=args.force, progress=not (args.quiet or args.json),
                          units=args.units, up=args.up, front=args.front, vertices=args.vertices,
                          regions=args.regions, regions_indexing=args.regions_indexing)
    start = time.perf_counter()
    result = prepare(args.sources, args.out, opts)
    m = result.manifest
    if result.up_to_date:
        if args.json:
            print(json.dumps({**summarise(m), "up_to_date": True}, indent=1))
        else:
            print(f"{args.out}: up to date (made by this same command from unchanged inputs; nothing "
                  "rewritten; --force rebuilds it)")
        return 0
    if not m.samples:
        return _nothing_written(args, m, time.perf_counter() - start)
    if args.json:
        print(json.dumps(summarise(m), indent=1))
    else:
        _print_prepare(m, args.out, time.perf_counter() - start)
    return 0


def _nothing_written(args: argparse.Namespace, m: Manifest, seconds: float) -> int:
    """No sequence could be written: the error line, then the summary of what was found."""
    from fxh_data.corpora import get_corpus

    kinds = get_corpus(args.corpus).layout
    first = (m.skipped or m.rejected or (None,))[0]
    cause = f" (first: {first.source}: {first.message})" if first else ""
    error = (f"no sequence could be written from {' '.join(args.sources)}: {m.counts.input_sequences} "
             f"found, {m.counts.skipped} skipped{cause}; expected {kinds}; nothing was kept in {args.out}")
    print(safe_text(f"fxh-data prepare: error: {error}"), file=sys.stderr)
    if args.json:
        print(json.dumps({"ok": False, "error": error, "counts": m.counts.to_json(),
                          **{k: [r.to_json() for r in getattr(m, k)] for k in ("skipped", "rejected", "ignored")}},
                         indent=1))
    else:
        _print_prepare(m, args.out, seconds, kept=False)
    return 1


def _print_prepare(m: Manifest, out: str, seconds: float, kept: bool = True) -> None:
    c = m.counts
    size = sum(sh.size for sh in m.shards)
    label = " [SYNTHETIC corpus]" if m.synthetic else ""
    print(f"{'prepared' if kept else 'not prepared'} {out}{label}: {c.written} of {c.input_sequences} "
          f"sequences written, {c.skipped} skipped; {len(m.shards)} shard(s), {size / 1e6:.1f} MB, "
          f"{sum(s.frames for s in m.samples)} frames at {m.fps} fps, recipe {m.normalisation.recipe}, "
          f"{seconds:.1f} s")
    if m.vertex_subset is not None:
        v = m.vertex_subset
        print(safe_text(f"vertex subset {v.file}: {v.kept} of {v.mesh_vertices} vertices kept, "
                        f"{v.kept_faces} of {v.mesh_faces} faces"))
    if m.regions is not None:
        g = m.regions
        print(safe_text(f"regions {g.folder} ({g.indexing} indexing): lve {g.lve.vertices}, "
                        f"fdd {g.fdd.vertices} vertices"))
    if m.float16_max_error is not None:
        print(f"float16 offsets: max error {m.float16_max_error:.3g} normalised units")
    for s in m.samples:
        if s.source_order is not None:
            moved = sum(c != i for i, c in enumerate(s.source_order))
            print(safe_text(f"  reordered {s.key}: {moved} of its {len(s.source_order)} channels were in another "
                            f"order; matched by name into the dataset's [{m.provenance.sequences[s.key]['motion']}]"))
    for s in m.skipped:
        print(safe_text(f"  skipped {s.key}: {s.reason}: {s.message} [{s.source}]"))
    for r in m.rejected[:20]:
        print(safe_text(f"  not used {r.source}: {r.reason}: {r.message}"))
    if len(m.rejected) > 20:
        print(f"  … and {len(m.rejected) - 20} more entries not used (see manifest.json 'rejected')")
    if kept:
        print(f"next: fxh-data validate {out}")
