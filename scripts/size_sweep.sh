#!/usr/bin/env bash
# Architecture-per-FLOP sweep: train each configs/sweep/*.toml for its 1000 steps, one after the
# other on one thread, resuming any that a previous session left unfinished. Then
#   .venv/bin/python benchmarks/training_report.py runs/*
# tabulates PSNR against steps, hours and GFLOP per light field (docs/training.md).
set -euo pipefail
cd "$(dirname "$0")/.."
for cfg in ${SWEEP:-configs/sweep/*.toml}; do
    name=$(basename "$cfg" .toml)
    out=runs/sweep-$name
    resume=()
    [[ -f $out/checkpoint.safetensors ]] && resume=(--resume)
    echo "== $name" >&2
    OMP_NUM_THREADS=1 .venv/bin/lfcam train "$cfg" --threads 1 --no-progress "${resume[@]}"
done
