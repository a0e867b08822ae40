"""``fxh-data validate``: prove a prepared dataset complete and uncorrupted."""

from __future__ import annotations

import argparse
import json
import os

from fxh_cli.options import ALL_CORES, add_timeout, int_in
from fxh_data.io.names import safe_text
from fxh_data.progress import MAX_JOBS

EPILOG = """\
examples:
  fxh-data validate prepared/            # exit 0 only when everything checks out
  fxh-data validate prepared/ --json --quiet
"""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    va = subparsers.add_parser("validate", help="prove a prepared dataset is complete and uncorrupted", epilog=EPILOG,
                               description="Check the schema, every checksum, the tar structure, shapes, dtypes, "
                                           "values, counts and splits. Exit status 0 only when everything passes, 1 "
                                           "otherwise.")
    va.add_argument("dataset", metavar="DIR",
                    help="a prepared dataset folder, or its URL (http(s)://, s3://: streamed into a verified local "
                         "cache first, or the cache hashed again and mended, then validated)")
    va.add_argument("--json", action="store_true", help="print the report as one JSON object (no progress bar)")
    va.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=ALL_CORES, metavar="N",
                    help="shards checked at once (default: all cores)")
    va.add_argument("--quiet", action="store_true", help="no progress bar")
    add_timeout(va)


def run(args: argparse.Namespace) -> int:
    from fxh_data.dataset.remote import local_folder
    from fxh_data.dataset.validate import validate
    from fxh_data.progress import bar

    # a URL: its cache hashed again first (a damaged cached file is fetched again), then validated
    args.dataset = local_folder(args.dataset, progress=not (args.quiet or args.json), verify=True, timeout=args.timeout)
    with bar(total=_shard_bytes(args.dataset), unit="B", unit_scale=True, desc="validate",
             disable=args.quiet or args.json) as b:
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


def _shard_bytes(folder: str) -> int:
    """The progress bar's total: the bytes of the folder's shards (0 when it is none)."""
    if not os.path.isdir(folder):
        return 0
    return sum(os.path.getsize(os.path.join(folder, n)) for n in os.listdir(folder) if n.startswith("shard-"))
