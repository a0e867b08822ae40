#!/usr/bin/env bash
# The main job on the embedded default, end to end: a SYNTHETIC BIWI-format corpus made on the
# spot (real BIWI topology, real speech, generated motion) → prepare → validate → inspect.
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: ./demo)
OUT="$(realpath -m "${1:-demo}")"
source "$(dirname "$0")/env.sh" core
rm -rf "$OUT"
fxh-data synth "$OUT/corpus" --subjects 4 --sentences 1-2,37-40,41-42,77-80 --seconds 1.2
fxh-data prepare "$OUT"/corpus/*.tgz -o "$OUT/prepared" --jobs 2
fxh-data validate "$OUT/prepared"
fxh-data inspect "$OUT/prepared"
