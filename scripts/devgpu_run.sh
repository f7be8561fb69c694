#!/usr/bin/env bash
# Runs the project's GPU work on the lent machine (see ../shared/devgpu/README.md for the
# two-call set-up). Usage: bash scripts/devgpu_run.sh STAGE...   (stages: tests bench reference sweep)
# Results go under $OUT (or out/gpu when OUT is unset).
set -uo pipefail
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONPATH=/tmp/site:$PWD/src WARP_CACHE_PATH=/tmp/wc GRAINDRILL_CACHE=/tmp/gc PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/card.txt"
for stage in "$@"; do
  case $stage in
    tests) python3 -m pytest tests/test_gpu.py -m gpu -q -p no:cacheprovider -o addopts="" 2>&1 | tail -15 ;;
    bench) python3 scripts/bench_grain.py --device cuda --card h100 --json "$OUT/bench_gpu.json" 2>&1 | tail -25 ;;
    reference)
      python3 -m graindrill.cli run reference --set 'physics.device="cuda"' --set grain.shear_modulus_scale=0.01 \
        --set physics.timestep=1.6e-4 --out "$OUT/reference" 2>&1 | tail -4
      python3 scripts/profile_run.py reference --set 'physics.device="cuda"' --set grain.shear_modulus_scale=0.01 \
        --set physics.timestep=1.6e-4 --steps 100 --json "$OUT/profile.json" 2>&1 | tail -10 ;;
    sweep)
      for rpm in 180 240; do
        python3 -m graindrill.cli run reference --set 'physics.device="cuda"' --set grain.shear_modulus_scale=0.01 \
          --set physics.timestep=1.6e-4 --set rotors.screws.rpm=$rpm --out "$OUT/sweep_$rpm" --quiet 2>&1 | tail -2
      done ;;
    *) echo "unknown stage $stage"; exit 2 ;;
  esac
done
