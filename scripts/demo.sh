#!/usr/bin/env bash
# The main job on the embedded default, end to end: a SYNTHETIC BIWI-format corpus made on the
# spot (real BIWI topology, real speech, generated motion) → prepare → validate → inspect →
# a short training run of the reference model (tiny random encoder: no download) → evaluation
# → a prediction driven by the real speech recording shipped in the package.
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: ./demo)
OUT="$(realpath -m "${1:-demo}")"
source "$(dirname "$0")/env.sh" demo
rm -rf "$OUT"
fxh-data synth "$OUT/corpus" --subjects 4 --sentences 1-6,37-40,41-46,77-80 --seconds 1.2
fxh-data prepare "$OUT"/corpus/*.tgz -o "$OUT/prepared" --jobs 2
fxh-data validate "$OUT/prepared"
fxh-data inspect "$OUT/prepared"
fxh-train "$OUT/prepared" -o "$OUT/run" --encoder tiny --freeze conv --lr 1e-3 --epochs 4
fxh-eval "$OUT/run" "$OUT/prepared" --split test --no-surface
SPEECH="$(python -c 'from fxh_data.assets import SPEECH_WAV; print(SPEECH_WAV)')"
fxh-predict "$OUT/run" "$SPEECH" -o "$OUT/predicted/speech.npy" --subject F2 --emotion expressive
echo "loss curve: $OUT/run/loss.png; prediction: $OUT/predicted/speech.npy (raw units)"
