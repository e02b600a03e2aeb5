#!/usr/bin/env bash
# One call on the GPU machine: build with CUDA, run the test suite (GPU tests included), the
# memory checker on a short run, and the throughput benchmark. Logs land in $OUT.
#   data: copy frames into .device/kitti (git-ignored) and name it in carry.
set -uo pipefail
OUT=${OUT:-/tmp/egoga-out}
mkdir -p "$OUT"
export EGOGA_KITTI_ROOT=${EGOGA_KITTI_ROOT:-$PWD/.device/kitti}
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
time (CMAKE_ARGS="-DCMAKE_CUDA_ARCHITECTURES=90" python3 -m pip install --no-build-isolation --no-deps -q . > "$OUT/build.log" 2>&1) || { tail -50 "$OUT/build.log"; exit 1; }
python3 -c "import egoga; print('has_cuda', egoga.has_cuda())"
if [ "${SKIP_TESTS:-0}" != 1 ]; then
  python3 -m pytest -q -x ${TESTS:-tests/test_cuda.py} 2>&1 | tee "$OUT/pytest.log" | tail -15
fi
if [ "${SANITIZE:-0}" = 1 ]; then
  timeout 150 compute-sanitizer --tool memcheck --print-limit 5 python3 -m egoga.cli run -n 4 --device cuda --no-plot --no-progress --out /tmp/sanit 2>&1 | tail -8 | tee "$OUT/memcheck.log"
  timeout 150 compute-sanitizer --tool racecheck --print-limit 5 python3 -m egoga.cli run -n 3 --device cuda --no-plot --no-progress --out /tmp/sanit 2>&1 | tail -5 | tee "$OUT/racecheck.log"
fi
if [ "${SKIP_BENCH:-0}" != 1 ]; then
  python3 benchmarks/bench_throughput.py --root "$EGOGA_KITTI_ROOT" --sequence ${SEQ:-07} ${BENCH_ARGS:-} --out "$OUT/bench.json" 2>&1 | tee "$OUT/bench.log"
fi
for b in ${BLOCK_VARIANTS:-}; do
  echo "--- EGOGA_CUDA_BLOCKS=$b"
  EGOGA_CUDA_BLOCKS=$b python3 benchmarks/bench_throughput.py --root "$EGOGA_KITTI_ROOT" --sequence ${SEQ:-07} --devices cuda --passes 2 --out "$OUT/bench_blocks$b.json" 2>&1 | tail -1
done
if [ "${NCU:-0}" = 1 ]; then
  timeout 240 ncu --clock-control none -k regex:ga_kernel -s 20 -c 2 --section SpeedOfLight --section LaunchStats \
    --section Occupancy --section WarpStateStats --section SchedulerStats --section MemoryWorkloadAnalysis \
    python3 -m egoga.cli run -n 30 --device cuda --no-plot --no-progress --out /tmp/ncu_run > "$OUT/ncu.txt" 2>&1
  grep -E "Duration|Elapsed Cycles|SM Frequency|Compute \(SM\) Throughput|Memory Throughput|Achieved Occupancy|Stall|Warp Cycles Per Issued|Issued Warp|No Eligible|L1/TEX Hit|L2 Hit|Registers|Block Size|Grid Size" "$OUT/ncu.txt" | head -60
fi
if [ "${GENS:-0}" = 1 ]; then
  python3 benchmarks/bench_generations.py --root "$EGOGA_KITTI_ROOT" --device cuda 2>&1 | tee "$OUT/generations.log"
fi
