#!/usr/bin/env bash
# The GPU reference runs, as they were made on the lent machine (one NVIDIA H100/H200, Python
# 3.12 with JAX+CUDA, no mujoco): install the carried wheels (.whl/: mujoco, mujoco-mjx,
# trimesh and their small dependencies), then each benchmark under its own time limit so that a
# slow one cannot take the others' results with it. Results land in $OUT (default results/).
#
#   git rev-parse --short HEAD > .whl/COMMIT   # here, before the call (carry .whl)
#   [SUITE_SECONDS=<the call's limit>] bash benchmarks/gpu_suite.sh [benchmark:seconds ...]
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
# SUITE_SECONDS (optional): the call's own limit; each benchmark's limit is cut so that the
# suite ends 15 s before it and the last tarball is still written
deadline=$(( $(date +%s) + ${SUITE_SECONDS:-100000} - 15 ))
for item in $names; do
  name=${item%%:*}; limit=${item##*:}
  start=$(date +%s)
  limit=$(( limit < deadline - start ? limit : deadline - start ))
  [ "$limit" -gt 0 ] || { echo "$name skipped: no time left" | tee -a "$RES/suite.txt"; continue; }
  # the log goes straight to $OUT: a benchmark stopped at its limit still shows its rows
  timeout "$limit" python -m "benchmarks.$name" --out "$RES" > "$OUT/$name.log" 2>&1
  echo "$name rc=$? $(( $(date +%s) - start )) s (limit $limit s)" | tee -a "$RES/suite.txt"
  grep -v "distance field" "$OUT/$name.log" | tail -4
  tar czf "$OUT/gpu-results.tgz" -C "$RES" .
done
