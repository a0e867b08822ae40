#!/usr/bin/env bash
# The main job on the embedded default, end to end: a SYNTHETIC BIWI-format corpus made on the
# spot (real BIWI topology, real speech, generated motion) → prepare → validate → inspect →
# a short training run of the reference model (tiny random encoder: no download) → evaluation
# → a prediction driven by the real speech recording shipped in the package → a test sequence
# exported to the trainers' layout, predicted from its audio, and rendered beside its ground truth.
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: ./demo)
OUT="$(realpath -m "${1:-demo}")"
source "$(dirname "$0")/env.sh" demo
# Start afresh, but never remove a folder this script did not make.
if [ -d "$OUT" ] && [ -n "$(ls -A "$OUT")" ]; then
  if [ ! -f "$OUT/.fxh-demo" ]; then
    echo "demo: $OUT is not empty and was not made by scripts/demo.sh; give another folder" >&2
    exit 2
  fi
  rm -rf "$OUT"
fi
mkdir -p "$OUT" && touch "$OUT/.fxh-demo"
fxh-data synth "$OUT/corpus" --subjects 4 --sentences 1-6,37-40,41-46,77-80 --seconds 1.2
fxh-data prepare "$OUT"/corpus/*.tgz -o "$OUT/prepared" --jobs 2
fxh-data validate "$OUT/prepared"
fxh-data inspect "$OUT/prepared"
fxh-train "$OUT/prepared" -o "$OUT/run" --encoder tiny --freeze conv --lr 1e-3 --epochs 4
fxh-eval "$OUT/run" "$OUT/prepared" --split test
SPEECH="$(python -c 'from fxh_data.assets import SPEECH_WAV; print(SPEECH_WAV)')"
fxh-predict "$OUT/run" "$SPEECH" -o "$OUT/predicted/speech.npy" --subject F2 --emotion expressive
fxh-data export "$OUT/prepared" -o "$OUT/faceformer" --audio aligned --quiet  # the frames' span: a prediction frame for frame with the scan
fxh-predict "$OUT/run" "$OUT/faceformer/wav/F2_79.wav" -o "$OUT/predicted/F2_79.npy" --subject F2 --emotion expressive
fxh-data preview "$OUT/prepared" --key F2_79 --npy "$OUT/predicted/F2_79.npy" -o "$OUT/preview/F2_79.mp4" --quiet
fxh-data export "$OUT/prepared" --format usd --npy "$OUT/predicted/F2_79.npy" --subject F2 -o "$OUT/predicted/F2_79.usd"
echo "loss curve: $OUT/run/loss.png; predictions: $OUT/predicted/ (raw units; F2_79.usd: USD, metres); preview: $OUT/preview/F2_79.mp4 and .png"
