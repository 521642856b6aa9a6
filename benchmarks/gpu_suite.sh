#!/usr/bin/env bash
# The GPU reference runs, as they were made on the lent machine (one NVIDIA H100/H200, Python
# 3.12 with JAX+CUDA, no mujoco): install the carried wheels (.whl/: mujoco, mujoco-mjx,
# trimesh and their small dependencies), then each benchmark under its own time limit so that a
# slow one cannot take the others' results with it. Results land in $OUT (default results/).
#
#   git rev-parse --short HEAD > .whl/COMMIT   # here, before the call (carry .whl)
#   bash benchmarks/gpu_suite.sh [benchmark:seconds ...]
set -uo pipefail
OUT=${OUT:-benchmarks/results}
# the device returns at most 8 files: results go to $RES and, after each benchmark, into one
# tarball in $OUT, so a benchmark killed at its limit leaves the others' results behind
RES=$(mktemp -d)
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
# the tree travels without .git: the caller writes `git rev-parse --short HEAD` to .whl/COMMIT
[ -f .whl/COMMIT ] && export MOTOJAX_COMMIT=$(cat .whl/COMMIT)
[ -e motojax/kernels ] || ln -sfn ../kernels motojax/kernels
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$RES/gpu.txt"
# Seen on an H200 (2026-12-14): each docking program compiles in ~25 s, solver_vs_scipy needs
# ~5 min (26 SciPy runs on the host CPU), pallas more than 150 s: run pallas in a call of its own.
names=${*:-"solve_batch:220 solver_vs_scipy:330"}
for item in $names; do
  name=${item%%:*}; limit=${item##*:}
  start=$(date +%s)
  timeout "$limit" python -m "benchmarks.$name" --out "$RES" > "$RES/$name.log" 2>&1
  echo "$name rc=$? $(( $(date +%s) - start )) s" | tee -a "$RES/suite.txt"
  grep -v "distance field" "$RES/$name.log" | tail -4
  tar czf "$OUT/gpu-results.tgz" -C "$RES" .
done
