#!/usr/bin/env bash
# One call on the GPU machine: an earlier tree and this one side by side on the same card. In each tree in
# turn, that tree's own benchmarks/device_kitti_check.sh (CUDA build, tests/test_cuda.py, KITTI 07 and 06
# with --device cuda and cpu: t_err, r_err, pairs/s, CUDA = CPU) and the throughput benchmark; this tree
# also checks CUDA = CPU on a 07 with washed-out frames (textureless fallbacks).
#   HEAD_TESTS: the test files this tree runs (default TESTS, else tests/test_cuda.py), e.g. new GPU tests.
#   data: .device/kitti (git-ignored; sequences/06, sequences/07, poses/), and the earlier tree in
#   .device/base (e.g. `git archive <commit> | tar -x -C .device/base`), both named in carry.
set -uo pipefail
OUT=${OUT:-/tmp/egoga-out}; mkdir -p "$OUT"
export EGOGA_KITTI_ROOT=$PWD/.device/kitti OMP_WAIT_POLICY=passive SEQS=${SEQS:-07 06}
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm,clocks.max.sm --format=csv
HEAD=$PWD
for tree in "$HEAD/.device/base" "$HEAD"; do
  tag=$(basename "$tree"); cd "$tree"
  echo "=== $tag $(date -u +%H:%M:%S)"
  if [ "$tree" = "$HEAD" ]; then t=${HEAD_TESTS:-${TESTS:-tests/test_cuda.py}}; else t=${TESTS:-tests/test_cuda.py}; fi
  OUT="$OUT/$tag" TESTS="$t" bash benchmarks/device_kitti_check.sh
  if [ "$tree" = "$HEAD" ]; then
    printf '[disturb]\nwashout_every = 20\nwashout_frames = 2\n' > /tmp/washout.toml
    for d in cuda cpu; do
      rm -rf "/tmp/ab_wash_$d"
      python3 -m egoga.cli run -d kitti -r "$EGOGA_KITTI_ROOT" -s 07 --device $d --config /tmp/washout.toml --no-plot \
        --no-progress --out "/tmp/ab_wash_$d" > "/tmp/ab_wash_$d.log" 2>&1 || tail -5 "/tmp/ab_wash_$d.log"
    done
    cmp /tmp/ab_wash_cuda/07_poses_kitti.txt /tmp/ab_wash_cpu/07_poses_kitti.txt && echo "07 washed out: CUDA poses byte-identical to CPU"
  fi
  python3 benchmarks/bench_throughput.py --root "$EGOGA_KITTI_ROOT" --sequence 07 --devices cuda --passes 3 --out "$OUT/bench_$tag.json" 2>&1 | tail -2
done
