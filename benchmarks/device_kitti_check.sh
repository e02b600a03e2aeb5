#!/usr/bin/env bash
# One call on the GPU machine after a change of the C++ core: the CUDA build and tests
# (benchmarks/device_run.sh), then the default on KITTI 06 and 07 with --device cuda and --device cpu,
# whose KITTI pose files must be byte-identical, with each run's t_err, r_err and pairs/s.
#   data: .device/kitti (git-ignored) holding sequences/06, sequences/07 (image_0, calib.txt,
#   times.txt) and poses/00-10.txt, named in carry. CONFIG="FILE ..." runs the sequences once more with
#   each config (a disturbance, say), SEQS names them (default 06 07).
set -uo pipefail
OUT=${OUT:-/tmp/egoga-out}; mkdir -p "$OUT"
export EGOGA_KITTI_ROOT=${EGOGA_KITTI_ROOT:-$PWD/.device/kitti} OMP_WAIT_POLICY=passive
TESTS=${TESTS:-tests/test_cuda.py} SKIP_BENCH=1 bash benchmarks/device_run.sh 2>&1 | tail -8
check() {  # $1: a label, $2...: extra arguments of egoga run
  local label=$1; shift
  for s in ${SEQS:-06 07}; do
    for d in cuda cpu; do
      rm -rf "/tmp/check_$d/$label/$s"
      python3 -m egoga.cli run -d kitti -r "$EGOGA_KITTI_ROOT" -s "$s" --device $d --no-plot --no-progress "$@" \
        --out "/tmp/check_$d/$label/$s" > "/tmp/check_${d}_$s.log" 2>&1 || tail -5 "/tmp/check_${d}_$s.log"
    done
    cmp "/tmp/check_cuda/$label/$s/${s}_poses_kitti.txt" "/tmp/check_cpu/$label/$s/${s}_poses_kitti.txt" \
      && echo "$label $s: CUDA poses byte-identical to CPU"
    for d in cuda cpu; do
      python3 - "/tmp/check_$d/$label/$s/summary.json" "$label" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
print(sys.argv[2], m["sequence"], m["device"], f"t_err {m['kitti']['t_err_pct']:.3f} r_err {m['kitti']['r_err_deg_per_100m']:.3f}",
      f"pairs/s {m['pairs_per_s']:.0f}", f"spanned {m['rotation_spanned_pairs']}")
PY
    done
  done
}
check default
for c in ${CONFIG:-}; do check "$(basename "$c" .toml)" -c "$c"; done
