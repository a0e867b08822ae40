"""``fxh-data inspect``: counts, durations and frames per subject and split, and the inputs skipped."""

from __future__ import annotations

import argparse
import json

from fxh_data.io.names import safe_text

EPILOG = """\
examples:
  fxh-data inspect prepared/
  fxh-data inspect prepared/ --json
  fxh-data inspect prepared/ --plot overview.png
"""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    ins = subparsers.add_parser("inspect", help="counts, durations and frames per subject and split; skipped inputs",
                                epilog=EPILOG,
                                description="Summarise a prepared dataset from its manifest: samples, frames and "
                                            "seconds per subject and per split of every preset, vertex count, recipe, "
                                            "shards, and the inputs skipped with their reasons. Reads no shard, "
                                            "unless --plot.")
    ins.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    ins.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ins.add_argument("--plot", metavar="OUT.png",
                     help="also draw durations per subject, frame counts, audio/scan mismatch and displacement per "
                          "region into a PNG (reads every shard)")
    ins.add_argument("--force", action="store_true", help="replace an existing --plot file")
    ins.add_argument("--quiet", action="store_true", help="no progress bar (--plot reads every shard)")


def run(args: argparse.Namespace) -> int:
    from fxh_data.dataset.manifest import load_manifest
    from fxh_data.dataset.reader import require_vertices
    from fxh_data.dataset.summary import summarise
    from fxh_data.exports.animation import dataset_space, dataset_units

    m = load_manifest(args.dataset)
    if args.plot:  # vertex displacements: refused before anything is printed
        require_vertices(m, "inspect --plot")
    space = dataset_space(m) if m.motion.is_vertices else None  # channels have no units or axes
    s = {**summarise(m), "units": dataset_units(m) if m.motion.is_vertices else None,
         "axes": None if space is None else {"up": space.up, "front": space.front}}
    if args.plot:
        from fxh_data.exports.plots import write_plot
        from fxh_data.io.outdir import check_new_file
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


ORDER_SHOWN = 5  # channels out of the canonical order that inspect names; the rest are counted
NAMES_SHOWN = 8  # names of a custom channel set that inspect shows


def _channels_line(r: dict, moved: list[dict] | None) -> str:
    """'channels: in arkit52's canonical order', or which stand elsewhere, or a custom set's names."""
    names = r["channels"]
    if moved is None:
        shown = ", ".join(names[:NAMES_SHOWN]) + (f" and {len(names) - NAMES_SHOWN} more" if len(names) > NAMES_SHOWN
                                                  else "")
        return f"channels: {shown}" if r.get("model") else f"channels ({r['channel_set']} set): {shown}"
    if not moved:
        return f"channels: in {r['channel_set']}'s canonical order"
    shown = ", ".join(f"{m['name']} at {m['position']} (canonical {m['canonical']})" for m in moved[:ORDER_SHOWN])
    more = f" and {len(moved) - ORDER_SHOWN} more" if len(moved) > ORDER_SHOWN else ""
    return f"channels: {len(moved)} out of {r['channel_set']}'s canonical order (0-based): {shown}{more}"


def _print_inspect(s: dict) -> None:
    t = s["total"]
    r = s["representation"]
    width = f"{s['vertices']} vertices" if r["kind"] == "vertices" else f"{len(r['channels'])} channels"
    print(f"{'SYNTHETIC ' if s['synthetic'] else ''}{s['corpus']} dataset: {t['samples']} samples, "
          f"{t['frames']} frames ({t['seconds'] / 60:.1f} min at {s['fps']} fps), {width}, "
          f"recipe {s['recipe']}, {s['vertex_encoding']}, {t['shards']} shard(s), {t['bytes'] / 1e6:.1f} MB")
    print(safe_text(f"motion: {s['motion']}"))
    if r["kind"] != "vertices":
        print(safe_text(_channels_line(r, s["channel_order"])))
    if s["units"] is not None:  # vertices
        axes = "axes not declared" if s["axes"] is None else f"up {s['axes']['up']}, front {s['axes']['front']}"
        print(f"space: {s['units']}, {axes}")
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
