#!/usr/bin/env bash
# One call on the GPU machine: an earlier tree and this one side by side on the same card. Each is built
# with CUDA in turn and runs KITTI 07 and 06 with --device cuda (t_err, r_err, pairs/s) and the throughput
# benchmark; this tree also runs tests/test_cuda.py and checks that its CUDA pose files equal the CPU's.
#   data: .device/kitti (git-ignored; sequences/06, sequences/07, poses/), and the earlier tree in
#   .device/base (e.g. `git archive <commit> | tar -x -C .device/base`), both named in carry.
set -uo pipefail
OUT=${OUT:-/tmp/egoga-out}; mkdir -p "$OUT"
export EGOGA_KITTI_ROOT=$PWD/.device/kitti OMP_WAIT_POLICY=passive
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm,clocks.max.sm --format=csv
HEAD=$PWD
for tree in "$HEAD/.device/base" "$HEAD"; do
  tag=$(basename "$tree"); cd "$tree"
  echo "=== $tag $(date -u +%H:%M:%S)"
  CMAKE_ARGS="-DCMAKE_CUDA_ARCHITECTURES=90" python3 -m pip install --no-build-isolation --no-deps -q . > "$OUT/build_$tag.log" 2>&1 || { tail -20 "$OUT/build_$tag.log"; continue; }
  cd /tmp
  for s in ${SEQS:-07 06}; do
    python3 -m egoga.cli run -d kitti -r "$EGOGA_KITTI_ROOT" -s "$s" --device cuda --no-plot --no-progress --out "/tmp/ab_$tag/$s" > "/tmp/ab_${tag}_$s.log" 2>&1 || tail -5 "/tmp/ab_${tag}_$s.log"
    python3 - "$tag" "$s" <<'PY'
import json, sys
tag, s = sys.argv[1:]
m = json.load(open(f"/tmp/ab_{tag}/{s}/summary.json"))
print(tag, s, m["device"], f"t_err {m['kitti']['t_err_pct']:.3f} r_err {m['kitti']['r_err_deg_per_100m']:.3f}", f"pairs/s {m['pairs_per_s']:.0f}")
PY
    cp "/tmp/ab_$tag/$s/${s}_poses_kitti.txt" "$OUT/${tag}_${s}_poses_kitti.txt"
  done
  if [ "$tree" = "$HEAD" ]; then
    (cd "$HEAD" && python3 -m pytest -q -x tests/test_cuda.py 2>&1 | tail -3)
    for s in ${SEQS:-07 06}; do
      python3 -m egoga.cli run -d kitti -r "$EGOGA_KITTI_ROOT" -s "$s" --device cpu --no-plot --no-progress --out "/tmp/ab_cpu/$s" > /tmp/ab_cpu_$s.log 2>&1
      cmp "/tmp/ab_cpu/$s/${s}_poses_kitti.txt" "/tmp/ab_$tag/$s/${s}_poses_kitti.txt" && echo "$s: CUDA poses byte-identical to CPU"
    done
    # frames without texture (their fallbacks) through both backends
    printf '[disturb]\nwashout_every = 20\nwashout_frames = 2\n' > /tmp/washout.toml
    for d in cuda cpu; do
      python3 -m egoga.cli run -d kitti -r "$EGOGA_KITTI_ROOT" -s 07 --device $d --config /tmp/washout.toml --no-plot \
        --no-progress --out "/tmp/ab_wash_$d" > "/tmp/ab_wash_$d.log" 2>&1 || tail -5 "/tmp/ab_wash_$d.log"
    done
    cmp /tmp/ab_wash_cuda/07_poses_kitti.txt /tmp/ab_wash_cpu/07_poses_kitti.txt && echo "07 washed out: CUDA poses byte-identical to CPU"
    python3 -c "import json; m = json.load(open('/tmp/ab_wash_cuda/summary.json')); print('07 washed out', m['device'], 't_err', round(m['kitti']['t_err_pct'], 3))"
  fi
  python3 "$tree/benchmarks/bench_throughput.py" --root "$EGOGA_KITTI_ROOT" --sequence 07 --devices cuda --passes 3 --out "$OUT/bench_$tag.json" 2>&1 | tail -4
done
