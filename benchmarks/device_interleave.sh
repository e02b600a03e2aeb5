#!/usr/bin/env bash
# One call on the GPU machine: the throughput of an earlier tree (.device/base) and this one, installed side by
# side and measured in turns (base, head, base, head), so that a busier host weighs on both alike.
#   data: .device/kitti and .device/base, named in carry.
set -uo pipefail
OUT=${OUT:-/tmp/egoga-out}; mkdir -p "$OUT"
export EGOGA_KITTI_ROOT=$PWD/.device/kitti OMP_WAIT_POLICY=passive
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm --format=csv,noheader
HEAD=$PWD
for t in base head; do
  src=$HEAD; [ $t = base ] && src=$HEAD/.device/base
  (cd "$src" && CMAKE_ARGS="-DCMAKE_CUDA_ARCHITECTURES=90" python3 -m pip install --no-build-isolation --no-deps -q \
     --target "/tmp/site_$t" . > "/tmp/build_$t.log" 2>&1) || { tail -20 "/tmp/build_$t.log"; exit 1; }
done
for round in 1 2; do
  for t in base head; do
    src=$HEAD; [ $t = base ] && src=$HEAD/.device/base
    echo "--- $t round $round"
    (cd "$src" && PYTHONPATH=/tmp/site_$t python3 benchmarks/bench_throughput.py --root "$EGOGA_KITTI_ROOT" \
       --sequence 07 --devices cuda --passes ${PASSES:-2} --out "$OUT/bench_${t}_$round.json" 2>&1 | tail -2)
  done
done
