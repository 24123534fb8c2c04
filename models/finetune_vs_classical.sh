#!/usr/bin/env bash
# Issue 17 item 3: fine-tuning the shipped model for a person against per-person classical
# models fitted on the same recording, scored on the same held-out holds and on a later session.
# The recording is the target's budget: 15 gestures x REPS (2) holds of HOLD (2) s = 60 s held.
# RECIPE overrides the fine-tune settings (default: the README's command); PEOPLE the persons.
# Needs `cargo build --release --bin daemon`; writes under OUT (/tmp/ft).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/ft}; mkdir -p "$OUT"
D=./target/release/daemon
MODEL=${MODEL:-models/table1-sim.safetensors}
REPS=${REPS:-2}; HOLD=${HOLD:-2}
RECIPE=${RECIPE:---epochs 8 --windows-per-epoch 2000 --augment --schedule cosine --lr 1e-3 --dropout 0.1}
TAG=${TAG:-readme}
for P in ${PEOPLE:-101 102}; do
  printf '[source]\nsubject_seed = %s\nsession_seed = 5\nrealtime = false\n' "$P" > "$OUT/c$P.toml"
  printf '[source]\nsubject_seed = %s\nsession_seed = 9\nrealtime = false\n' "$P" > "$OUT/l$P.toml"
  [ -s "$OUT/me-$P.mcap" ] || $D collect --config "$OUT/c$P.toml" --out "$OUT/me-$P.mcap" --reps "$REPS" --hold "$HOLD" --rest 0.5 --ready 0.5 --quiet | tail -1
  [ -s "$OUT/later-$P.mcap" ] || $D collect --config "$OUT/l$P.toml" --out "$OUT/later-$P.mcap" --reps 2 --hold 3 --rest 0.5 --ready 0.5 --quiet | tail -1
  # shellcheck disable=SC2086  # RECIPE is a list of flags
  /usr/bin/time -f "%e s wall, %U s user" .venv/bin/python -m emg_hand.train --finetune "$MODEL" \
    --session "$OUT/me-$P.mcap" --eval-session "$OUT/later-$P.mcap" --split tail \
    --out "$OUT/ft-$TAG-$P.safetensors" --out-dir "$OUT/out-$TAG-$P" $RECIPE \
    --baselines --eval-precision auto --threads 2 > "$OUT/train-$TAG-$P.log" 2>&1
  echo "person $P ($TAG): $(tail -1 "$OUT/train-$TAG-$P.log")"
done
