"""``fxh-eval``: metrics of a trained run's checkpoint, or of folders of any model's predictions,
on a split, beside the template and mean-offset baselines."""

from __future__ import annotations

import argparse
import json
import sys

from fxh_cli.errors import run_command
from fxh_cli.options import Parser
from fxh_data.errors import UsageError

EPILOG = """\
examples:
  fxh-eval runs/fxh prepared/ --split test
  fxh-eval runs/fxh prepared/ --split test-B --preset codetalker --checkpoint last --json
  fxh-eval runs/fxh prepared/ --csv out/test.csv        # also one row per sequence and method
  fxh-eval --predictions out/faceformer out/codetalker prepared/ --units raw --preset codetalker --split test-A
  fxh-eval --predictions RUN/BIWI/CodeTalker_s2/result/npy test-only/ --units normalised --preset codetalker \
      --split test-B --condition all      # CodeTalker's names, every training condition of an unseen subject
"""


def build_parser() -> Parser:
    from fxh_data.dataset.predictions import NAMINGS
    from fxh_model.modes import POINTERS

    p = Parser(prog="fxh-eval", epilog=EPILOG,
               usage="%(prog)s [options] CHECKPOINT DATASET\n       %(prog)s --predictions --units raw|normalised "
                     "[options] DIR [DIR ...] DATASET",
               description="MVE, LVE, FDD and FaceXHuBERT's mean face vertex error (distance to the ground-truth "
                           "surface) on a split, in normalised and raw units, beside the template and mean-offset "
                           "baselines: of a trained run's checkpoint, or of folders of any model's predictions.")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="CHECKPOINT DATASET: a run directory (or a checkpoint folder in one) and a prepared dataset; "
                        "with --predictions: DIR [DIR ...] DATASET")
    p.add_argument("--split", default="test",
                   help="the split to score: train, val, test (faceXhubert, vocaset), test-A or test-B (codetalker)")
    p.add_argument("--preset", default=None,
                   help="split preset: faceXhubert, codetalker or vocaset (default: the dataset's)")
    p.add_argument("--checkpoint", dest="pointer", choices=POINTERS,
                   help="which checkpoint of a run directory: best (lowest validation loss) or last; default: best, "
                        "else last. The table and --json say which was used")
    p.add_argument("--predictions", action="store_true",
                   help="score folders of .npy predictions of any model, one per key of the split (named as fxh, "
                        "FaceFormer/CodeTalker or FaceXHuBERT save them: --naming), (T, V*3), (T, V, 3) or "
                        "(1, T, V*3) on the dataset's topology and frame count; other .npy files are listed and "
                        "ignored. Each folder is a row of the table, named after it")
    p.add_argument("--units", choices=("raw", "normalised"),
                   help="with --predictions (required): the predictions' units, the corpus' raw ones or the dataset's "
                        "normalised ones")
    p.add_argument("--crop", action="store_true",
                   help="with --predictions: cut predictions longer than their ground truth to its length, as "
                        "CodeTalker's metric script does (default: any other frame count is refused)")
    p.add_argument("--naming", choices=NAMINGS, default=None,
                   help="with --predictions: how the files are named: fxh (<key>.npy), faceformer or codetalker "
                        "(<wav stem>_condition_<subject>.npy, BIWI stems F2_e37), faceXhubert (main.py's "
                        "F2_77_condition_F2.npy, predict.py's <stem>_<emotional|neutral>_<subject>_Condition_"
                        "<subject>.npy); default auto: the one the folder's names follow (docs/facts.md §10)")
    p.add_argument("--condition", metavar="SUBJECT|own|all", default=None,
                   help="with --predictions named by a peer: which conditioning subject's prediction of each sample "
                        "is scored: own (default: the sample's own subject, else its only one, as CodeTalker's "
                        "main/cal_metric.py), a training subject such as F2, or all (each scored, the metrics "
                        "averaged over them per sequence: a subject unseen in training). Peers' predictions longer "
                        "than their ground truth are cut to its length, as that script does")
    p.add_argument("--no-surface", action="store_true",
                   help="skip the mean face vertex error (exact; ~6 ms per predicted frame of the BIWI face on two "
                        "cores, in each unit)")
    p.add_argument("--regions", metavar="DIR",
                   help="lve.txt and fdd.txt (lip and upper-face vertex indices) for a topology other than BIWI's, "
                        "e.g. FLAME's; default: those the dataset recorded (fxh-data prepare --regions), else BIWI's "
                        "on its topology; without any, LVE/FDD are not computed""")
    p.add_argument("--rig", metavar="RIG",
                   help="a weights dataset's blendshape rig (a folder of OBJs named by channel, a .gltf/.glb with "
                        "morph targets, an Audio2Face-3D .npz): the predictions and the ground truth decoded through "
                        "it are scored by MVE, and with --regions (lve.txt, fdd.txt indexing the rig's topology) LVE "
                        "and FDD, beside the per-channel errors")
    p.add_argument("--csv", metavar="PATH", help="also write one row per sequence and method: key, subject, frames, "
                                                 "method and every metric")
    p.add_argument("--force", action="store_true", help="replace an existing --csv file")
    p.add_argument("--json", action="store_true", help="print, instead of the table, the summary, the checkpoint or "
                                                       "folders scored and the per-sequence rows")
    p.add_argument("--device", default="auto", help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if args.predictions:
        if len(args.paths) < 2 or args.pointer:
            p.error("--predictions takes DIR [DIR ...] DATASET and --units raw|normalised, and no --checkpoint")
    elif len(args.paths) != 2 or args.units or args.crop or args.naming or args.condition:
        p.error("give CHECKPOINT DATASET (--units, --crop, --naming and --condition go with --predictions)")
    return run_command("fxh-eval", lambda: _evaluate(args), prefer="model")


def _evaluate(args: argparse.Namespace) -> int:
    """Score as asked; print the notes and the table (or JSON)."""
    r = _score(args)
    for name, folder in r.get("predictions", {}).items():
        if folder["ignored"]:
            print(f"fxh-eval: note: {name}: ignored {len(folder['ignored'])} .npy files that are no key of "
                  f"{r['preset']}:{r['split']}: {', '.join(folder['ignored'])}", file=sys.stderr)
        if folder["cropped"]:
            print(f"fxh-eval: note: {name}: {folder['cropped']} predictions cut to their ground truth's length "
                  f"({'--crop' if folder['naming'] == 'fxh' else 'as the ' + folder['naming'] + ' protocol does'})",
                  file=sys.stderr)
        if folder["unscored"]:
            print(f"fxh-eval: note: {name}: {len(folder['unscored'])} predictions of other conditions not scored "
                  f"(condition: {folder['condition']}): {', '.join(folder['unscored'])}", file=sys.stderr)
    for baseline, why in r.get("left_out", {}).items():
        print(f"fxh-eval: note: no {baseline} baseline: {why}", file=sys.stderr)
    if "channels" not in r and r["regions"] is None:
        print("fxh-eval: note: LVE and FDD need lip and upper-face vertex lists, which this topology "
              f"({r['vertices']} vertices) has none of: give them with --regions DIR (lve.txt, fdd.txt) here, or to "
              "fxh-data prepare to record them in the dataset", file=sys.stderr)
    print(json.dumps(r, indent=1) if args.json else _table(r))
    return 0


def _score(args: argparse.Namespace) -> dict:
    """The checkpoint's or the prediction folders' scores (and the --csv rows written)."""
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.io.outdir import check_new_file
    from fxh_model.evaluation.evaluate import evaluate_checkpoint, read_regions, score_predictions, write_csv

    *sources, dataset = args.paths
    if args.csv:
        check_new_file(args.csv, args.force, inputs=tuple(args.paths), option="--csv")
    regions = None if args.regions is None else read_regions(args.regions)
    rig = None
    if args.rig is not None:
        from fxh_data.motion.rig import load_rig

        rig = load_rig(args.rig)
    ds = PreparedDataset(dataset)
    options = dict(surface=not args.no_surface, progress=not (args.quiet or args.json), regions=regions, rig=rig)
    if args.predictions and args.units is None and ds.manifest.motion.is_vertices:
        raise UsageError("--predictions of vertices takes --units raw|normalised (the predictions' units)")
    if args.predictions:
        r = score_predictions(ds, args.split, args.preset, sources, args.units, args.crop, naming=args.naming or "auto",
                              condition=args.condition or "own", **options)
    else:
        r = evaluate_checkpoint(sources[0], ds, args.split, args.preset, args.pointer, args.device, **options)
    if args.csv:
        write_csv(args.csv, r)
    return r


def _raw_units(units: str) -> str:
    """The raw columns' unit as the header names it: the dataset's declared one."""
    return "the corpus' own units (not declared: prepare --units)" if units == "raw units" else units
def _regions_text(r: dict) -> str:
    """The header's words for the LVE/FDD regions used (empty for none)."""
    lists = r.get("region_lists")
    if not lists:
        return ""
    counts = f"lve {lists['lve_vertices']}, fdd {lists['fdd_vertices']} vertices"
    if r["regions"] == "dataset":
        rec = lists["recorded"]
        return (f"; regions: the dataset's ({counts}; from {rec['folder']}, {rec['indexing']} indexing, "
                f"lve sha256 {rec['lve']['sha256'][:12]}, fdd sha256 {rec['fdd']['sha256'][:12]})")
    return f"; regions: {'BIWI bundled' if r['regions'] == 'biwi' else '--regions'} ({counts})"


def _source(r: dict) -> str:
    """The table's first line: the checkpoint or the prediction folders scored."""
    if "checkpoint" in r:
        c = r["checkpoint"]
        named = "; " + " and ".join(c["pointers"]) if c["pointers"] else ""
        return f"checkpoint {c['path']} (epoch {c['epoch']}{named})"
    return "predictions: " + ", ".join(f"{n} ({f['path']}, {f['units']} units)" for n, f in r["predictions"].items())


def _channel_table(r: dict) -> str:
    """fxh-eval's table of a weights or parameters dataset: a row per method (MAE, RMSE over every
    channel, and the vertex metrics after decoding through the rig), then a row per channel, its
    MAE and RMS for each method."""
    cols = list(next(iter(r["results"].values())))
    methods = list(r["results"])
    width = max(12, *(len(n) + 2 for n in methods))
    decoded = r["decoded"]
    lines = [_source(r),
             f"{r['preset']}:{r['split']}: {r['sequences']} sequences, {r['frames']} frames; {r['motion']}; "
             "errors in the channels' own units, predictions matched to the dataset's channels by name"
             + ("" if decoded is None else f"; MVE/LVE/FDD after decoding through {decoded['rig']} "
                f"({decoded['vertices']} vertices, the rig's units; LVE/FDD squared units"
                + (")" if decoded["regions"] else "; LVE/FDD not computed: no --regions)")),
             f"{'':<{width}}" + "".join(f"{k.upper():>12}" for k in cols)]
    lines += [f"{name:<{width}}" + "".join(f"{res[k]:>12.4g}" for k in cols) for name, res in r["results"].items()]
    names = max(12, *(len(c) + 2 for c in r["channels"]))
    lines.append(f"{'per channel':<{names}}" + "".join(f"{m[:10] + ' ' + k.upper():>16}" for m in methods
                                                       for k in ("mae", "rms")))
    lines += [f"{c:<{names}}" + "".join(f"{r['per_channel'][m][c][k]:>16.4g}" for m in methods for k in ("mae", "rms"))
              for c in r["channels"]]
    return "\n".join(lines)


def _table(r: dict) -> str:
    """fxh-eval's table: what was scored and in which units, then a row per method."""
    if "channels" in r:
        return _channel_table(r)
    cols = list(next(iter(r["results"].values())))
    source = _source(r)
    width = max(12, *(len(n) + 2 for n in r["results"]))
    lines = [source,
             f"{r['preset']}:{r['split']}: {r['sequences']} sequences, {r['frames']} frames; normalised units: "
             f"{r['normalisation']} ({r['normalised_units']}); raw: {_raw_units(r['raw_units'])}; "
             "LVE/FDD squared units" + ("" if r["regions"] else "; LVE/FDD not computed: no regions for this "
                                                                "topology, see --regions") + _regions_text(r),
             f"{'':<{width}}" + "".join(f"{k.removesuffix('_raw').upper() + (' raw' if k.endswith('_raw') else ''):>12}"
                                       for k in cols)]
    lines += [f"{name:<{width}}" + "".join(f"{res[k]:>12.4g}" for k in cols) for name, res in r["results"].items()]
    if "protocol" in r:
        pr = r["protocol"]
        lines.append(f"protocol: recipe {pr['recipe']}; predictions in {pr['units']} units; regions "
                     f"{pr['regions'] or 'none'}; split {pr['split']}")
        lines += [f"  {name}: naming {pr['naming'][name]}; condition: {pr['condition'][name]}; crop: "
                  f"{pr['crop'][name]}" for name in pr["naming"]]
    return "\n".join(lines)

