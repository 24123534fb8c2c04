#!/usr/bin/env bash
# Issue 17 item 3: fine-tuning the shipped model for a person against per-person classical
# models fitted on the same recording, scored on the same held-out holds and a later session.
set -euo pipefail
cd "$(dirname "$0")/.."; mkdir -p "${OUT:-/tmp/ft}"
D=./target/release/daemon
MODEL=${MODEL:-models/table1-sim.safetensors}
for P in 101 102; do
  printf '[source]\nsubject_seed = %s\nsession_seed = 5\nrealtime = false\n' $P > ${OUT:-/tmp/ft}/c$P.toml
  printf '[source]\nsubject_seed = %s\nsession_seed = 9\nrealtime = false\n' $P > ${OUT:-/tmp/ft}/l$P.toml
  $D collect --config ${OUT:-/tmp/ft}/c$P.toml --out ${OUT:-/tmp/ft}/me-$P.mcap --reps 3 --hold 3 --rest 0.5 --ready 0.5 --quiet | tail -1
  $D collect --config ${OUT:-/tmp/ft}/l$P.toml --out ${OUT:-/tmp/ft}/later-$P.mcap --reps 2 --hold 3 --rest 0.5 --ready 0.5 --quiet | tail -1
  .venv/bin/python -m emg_hand.train --finetune $MODEL --session ${OUT:-/tmp/ft}/me-$P.mcap --eval-session ${OUT:-/tmp/ft}/later-$P.mcap \
    --out ${OUT:-/tmp/ft}/ft-$P.safetensors --out-dir ${OUT:-/tmp/ft}/out-$P --epochs 3 --windows-per-epoch 2000 --dropout 0.3 \
    --baselines --eval-precision auto --threads 2 > ${OUT:-/tmp/ft}/train-$P.log 2>&1
  echo "person $P done"
done
