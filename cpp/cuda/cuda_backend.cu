// CUDA backend: the whole GA search of a frame pair in one cooperative kernel, on the same
// host-device operators (egoga/cost.hpp, egoga/ga_ops.hpp) as the CPU backend.
//
// Layout of one search (one launch, no host round trip per generation):
//   every block keeps its own copy of the population in shared memory; in each generation the
//   blocks split the reference cells, each warp accumulates whole candidates over its block's
//   cells, and adds its integer partial sums to a global accumulator (atomics on integers are
//   order-independent, so the costs are bit-identical to the CPU's). After one grid-wide barrier
//   every block reads the same sums, sorts and breeds the same population (same Philox draws),
//   and takes the same stopping decision: no second barrier, no host in the loop.

#include <cooperative_groups.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "egoga/backend.hpp"
#include "egoga/cost.hpp"
#include "egoga/errors.hpp"
#include "egoga/ga_ops.hpp"

namespace cg = cooperative_groups;

namespace egoga {

namespace {

constexpr int kThreads = 256;
constexpr int kWarps = kThreads / 32;

void check(cudaError_t e, const char* what) {
  if (e != cudaSuccess) {
    // Clear the runtime's last error: left set, the next unrelated EGOGA_CK(cudaGetLastError()) (after any
    // later launch, of this backend or another) reported this failure again. A sticky error (the context
    // is lost) stays sticky whatever this does.
    cudaGetLastError();
    std::ostringstream s;
    s << "CUDA error in " << what << ": " << cudaGetErrorName(e) << ": " << cudaGetErrorString(e);
    throw BackendError(s.str());
  }
}

#define EGOGA_CK(call) check((call), #call)

/// A <<<>>> launch of `kernel` on `stream`, checked: a launch reports its own failure through the calling
/// thread's last error (cudaGetLastError after it), so that is cleared first. Left set by a failed call
/// elsewhere in the program (a cudaMalloc of its own, the runtime linked statically into both), it was
/// reported as this launch's failure. (The cooperative launch returns its own error: EGOGA_CK it.)
template <typename... Params, typename... Args>
void launch(void (*kernel)(Params...), int blocks, cudaStream_t stream, const char* what, Args&&... args) {
  cudaGetLastError();
  kernel<<<blocks, kThreads, 0, stream>>>(std::forward<Args>(args)...);
  check(cudaGetLastError(), what);
}

/// Device-side copy of the BEV map.
struct DeviceMap {
  const float* map_u;
  const float* map_v;
  const std::uint8_t* valid;
  const std::uint8_t* valid4;
  const std::int32_t* cells;
  int n;        // grid cells
  int n_cells;  // valid (reference) cells
  int taps;
  BevGrid grid;
  int img_w;
  int img_h;
};

/// Result of one search, written by block 0.
struct DeviceResult {
  Motion motion;
  double cost;
  std::uint32_t count;
  int generations;
  unsigned long long evaluations;
};

/// Integer accumulator in global memory (one per candidate and buffer).
struct DeviceAccum {
  unsigned long long sse;
  unsigned long long count;
};

__device__ void warp_sum(unsigned long long* a, unsigned long long* b) {
  for (int o = 16; o > 0; o >>= 1) {
    *a += __shfl_down_sync(0xffffffffu, *a, o);
    *b += __shfl_down_sync(0xffffffffu, *b, o);
  }
}

// BEV of one frame (the image-to-BEV resampling, bev_cell_value) plus its texture statistics.
__global__ void bev_kernel(const std::uint8_t* img, int stride, DeviceMap m, float* out, StatsAccum* stats) {
  StatsAccum local;
  for (int i = blockIdx.x * blockDim.x + threadIdx.x; i < m.n; i += gridDim.x * blockDim.x) {
    float v = 0.0f;
    if (m.valid[i]) {
      v = bev_cell_value(img, stride, m.img_w, m.img_h, m.map_u, m.map_v, m.n, m.taps, i);
      accumulate_stat(v, &local);
    }
    out[i] = v;
  }
  unsigned long long s1 = local.s1, s2 = local.s2, n = local.n;
  for (int o = 16; o > 0; o >>= 1) {
    s1 += __shfl_down_sync(0xffffffffu, s1, o);
    s2 += __shfl_down_sync(0xffffffffu, s2, o);
    n += __shfl_down_sync(0xffffffffu, n, o);
  }
  if ((threadIdx.x & 31) == 0) {
    atomicAdd(reinterpret_cast<unsigned long long*>(&stats->s1), s1);
    atomicAdd(reinterpret_cast<unsigned long long*>(&stats->s2), s2);
    atomicAdd(reinterpret_cast<unsigned long long*>(&stats->n), n);
  }
}

/// Shared-memory state of one block: its copy of the population and its slice of the reference.
struct BlockPop {
  Motion* pop;
  Motion* tmp_pop;
  double* cost;
  double* tmp_cost;
  std::uint32_t* count;
  std::uint32_t* tmp_count;
  int* order;
  WarpCoeffs* coeffs;
  float* ref_value;  // reference BEV value of each cell of the slice
  float* ref_r;      // its row, as float
  float* ref_c;      // its column, as float
};

/// Dynamic shared memory of the GA kernel for population P and a slice of `slice` cells.
std::size_t ga_smem_bytes(int P, int slice) {
  return static_cast<std::size_t>(P) * (2 * sizeof(double) + 2 * sizeof(Motion) + 2 * sizeof(std::uint32_t) +
                                        sizeof(int) + sizeof(WarpCoeffs)) +
         static_cast<std::size_t>(slice) * 3 * sizeof(float);
}

// Eq. 11 for small populations: each element's rank is the number of elements that rank before it
// under (cost, position), a strict total order, so the ranks are a permutation: the same order as
// the CPU's std::sort, with two barriers instead of a bitonic network's log2(P)^2 / 2.
__device__ void block_rank_sort(BlockPop s, int P) {
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    const double ci = s.cost[i];
    int rank = 0;
    for (int j = 0; j < P; ++j) rank += ranks_before(s.cost[j], j, ci, i) ? 1 : 0;
    s.tmp_pop[rank] = s.pop[i];
    s.tmp_count[rank] = s.count[i];
    s.tmp_cost[rank] = ci;
  }
  __syncthreads();
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    s.pop[i] = s.tmp_pop[i];
    s.count[i] = s.tmp_count[i];
    s.cost[i] = s.tmp_cost[i];
  }
  __syncthreads();
}

// Eq. 11: sort the population by (cost, position) with a bitonic network (P is a power of two).
__device__ void block_sort(BlockPop s, int P) {
  if (P <= 256) {
    block_rank_sort(s, P);
    return;
  }
  double* key = s.tmp_cost;
  int* idx = s.order;
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    key[i] = s.cost[i];
    idx[i] = i;
  }
  __syncthreads();
  for (int k = 2; k <= P; k <<= 1) {
    for (int j = k >> 1; j > 0; j >>= 1) {
      for (int i = threadIdx.x; i < P; i += blockDim.x) {
        const int l = i ^ j;
        if (l > i) {
          const bool ascending = (i & k) == 0;
          const bool l_first = ranks_before(key[l], idx[l], key[i], idx[i]);
          if (l_first == ascending) {
            const double tk = key[i];
            key[i] = key[l];
            key[l] = tk;
            const int ti = idx[i];
            idx[i] = idx[l];
            idx[l] = ti;
          }
        }
      }
      __syncthreads();
    }
  }
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    s.tmp_pop[i] = s.pop[idx[i]];
    s.tmp_count[i] = s.count[idx[i]];
  }
  __syncthreads();
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    s.pop[i] = s.tmp_pop[i];
    s.count[i] = s.tmp_count[i];
    s.cost[i] = key[i];
  }
  __syncthreads();
}

// Eq. 8-10 for candidates [first, last) over this block's slice of the reference cells: each warp
// takes whole candidates, four at a time and interleaved (four independent load chains per lane),
// and adds its integer partial sums to acc[e].
__device__ void evaluate_slice(const BlockPop& s, int first, int last, int slice, const float* cur,
                               const DeviceMap& m, float clamp_sq, DeviceAccum* acc) {
  constexpr int kInterleave = 4;
  const int warp = threadIdx.x >> 5;
  const int lane = threadIdx.x & 31;
  for (int e0 = first + warp; e0 < last; e0 += kInterleave * kWarps) {
    WarpCoeffs w[kInterleave];
    bool on[kInterleave];
    CostAccum a[kInterleave];
#pragma unroll
    for (int j = 0; j < kInterleave; ++j) {
      const int e = e0 + j * kWarps;
      on[j] = e < last;
      w[j] = s.coeffs[on[j] ? e : e0];
    }
    for (int k = lane; k < slice; k += 32) {
      const float fr = s.ref_r[k];
      if (fr < 0.0f) continue;  // outside the corridor
      const float rv = s.ref_value[k];
      const float fc = s.ref_c[k];
#pragma unroll
      for (int j = 0; j < kInterleave; ++j)
        if (on[j]) accumulate_sample(rv, fr, fc, cur, m.valid4, m.grid, w[j], clamp_sq, &a[j]);
    }
#pragma unroll
    for (int j = 0; j < kInterleave; ++j) {
      unsigned long long sse = a[j].sse, cnt = a[j].count;
      warp_sum(&sse, &cnt);
      if (on[j] && lane == 0 && cnt > 0) {
        atomicAdd(&acc[e0 + j * kWarps].sse, sse);
        atomicAdd(&acc[e0 + j * kWarps].count, cnt);
      }
    }
  }
}

/// Per-search inputs of the GA kernel.
struct SearchArgs {
  GaParams p;
  Corridor corridor;  // reference cells outside it are left out of every cost
  const Motion* lut;
  int lut_size;
  Motion prior;
  std::uint32_t frame;
  const float* ref;
  const float* cur;
  const StatsAccum* cur_stats;  // texture statistics of the new frame (textureless test)
  double ref_std;               // texture std of the reference frame
  double min_texture_std;
  int has_ref;                  // 0 for the first frame: nothing to search
  /// The blocks' reference slices in global memory, 3 * slice floats a block (value, row, column), where
  /// they do not fit a block's shared memory beside the population; nullptr: in shared memory.
  float* ref_slices;
};

// One odometry step's search (eq. 7-14) in one cooperative launch: grid.sync() is the only barrier
// per generation. Writes result->generations = -1 when no search ran (first or textureless frame).
__global__ void __launch_bounds__(kThreads) ga_kernel(DeviceMap m, SearchArgs a, DeviceAccum* accum /* [3][P] */,
                                                      DeviceResult* result) {
  cg::grid_group grid = cg::this_grid();
  extern __shared__ __align__(16) unsigned char smem[];
  const GaParams& p = a.p;
  const int P = p.population;
  const int half = P / 2;
  const int per_block = (m.n_cells + gridDim.x - 1) / gridDim.x;
  const int cell_begin = min(m.n_cells, static_cast<int>(blockIdx.x) * per_block);
  const int slice = min(m.n_cells, cell_begin + per_block) - cell_begin;
  BlockPop s;
  s.cost = reinterpret_cast<double*>(smem);
  s.tmp_cost = s.cost + P;
  s.coeffs = reinterpret_cast<WarpCoeffs*>(s.tmp_cost + P);
  s.pop = reinterpret_cast<Motion*>(s.coeffs + P);
  s.tmp_pop = s.pop + P;
  s.count = reinterpret_cast<std::uint32_t*>(s.tmp_pop + P);
  s.tmp_count = s.count + P;
  s.order = reinterpret_cast<int*>(s.tmp_count + P);
  // The slice in shared memory after the population, or this block's part of the global slices (written
  // and read by this block alone: the __syncthreads below publishes the block's writes to itself).
  s.ref_value = a.ref_slices ? a.ref_slices + static_cast<std::size_t>(blockIdx.x) * 3 * per_block
                             : reinterpret_cast<float*>(s.order + P);
  s.ref_r = s.ref_value + per_block;
  s.ref_c = s.ref_r + per_block;
  __shared__ int stop_flag;
  __shared__ GaProgress prog;

  // Textureless frames are not searched (the host falls back on the prior): the same decision in
  // every block, from the same integer statistics.
  if (threadIdx.x == 0) {
    const FrameStats st = finish_stats(*a.cur_stats);
    stop_flag = (!a.has_ref || textureless_pair(st.stddev, a.ref_std, a.min_texture_std)) ? 1 : 0;
  }
  __syncthreads();
  if (stop_flag) {
    if (blockIdx.x == 0 && threadIdx.x == 0) result->generations = -1;
    return;
  }
  // This block's slice of the reference: values and cell coordinates, once per search.
  for (int k = threadIdx.x; k < slice; k += blockDim.x) {
    const int cell = m.cells[cell_begin + k];
    float fr, fc;
    cell_coords(m.grid, cell, &fr, &fc);
    s.ref_value[k] = a.ref[cell];
    s.ref_r[k] = in_corridor(m.grid, a.corridor, fr, fc) ? fr : -1.0f;  // -1: outside, skipped
    s.ref_c[k] = fc;
  }
  // Eq. 7: every block seeds the same population.
  for (int i = threadIdx.x; i < P; i += blockDim.x) {
    s.pop[i] = seed_candidate(i, p, a.lut, a.lut_size, a.prior, a.frame);
    s.cost[i] = kInvalidCost;
    s.count[i] = 0u;
    s.coeffs[i] = warp_coeffs(m.grid, s.pop[i]);  // eq. 9 coefficients, once per candidate
  }
  if (threadIdx.x == 0) prog = GaProgress();
  __syncthreads();

  int generation = 0;
  int first = 0;  // candidates [first, P) are evaluated this generation
  for (;;) {
    DeviceAccum* acc = accum + static_cast<std::size_t>(generation % 3) * P;
    if (blockIdx.x == 0) {
      // Zero the buffer of the next generation (nobody reads it any more: see the file comment).
      DeviceAccum* next = accum + static_cast<std::size_t>((generation + 1) % 3) * P;
      for (int i = threadIdx.x; i < P; i += blockDim.x) next[i] = DeviceAccum{0ull, 0ull};
    }
    evaluate_slice(s, first, P, slice, a.cur, m, p.clamp_sq, acc);
    grid.sync();
    for (int i = first + threadIdx.x; i < P; i += blockDim.x) {
      CostAccum c;
      // L2 reads (__ldcg): other blocks' atomics are not in this SM's L1.
      c.sse = __ldcg(&acc[i].sse);
      c.count = static_cast<std::uint32_t>(__ldcg(&acc[i].count));
      s.cost[i] = finish_cost(c, p.min_count);
      s.count[i] = c.count;
    }
    __syncthreads();
    block_sort(s, P);
    if (threadIdx.x == 0) {
      prog.generation = generation;
      stop_flag = ga_update(&prog, s.cost[0], p) ? 1 : 0;  // eq. 14
    }
    __syncthreads();
    if (stop_flag) break;
    generation += 1;
    // Eq. 12-13: refill the worse half from the sorted elite half.
    for (int slot = half + threadIdx.x; slot < P; slot += blockDim.x) {
      const Motion child = make_child(slot, generation, p, s.pop, half, a.frame);
      s.tmp_pop[slot] = child;
      s.coeffs[slot] = warp_coeffs(m.grid, child);
    }
    __syncthreads();
    for (int slot = half + threadIdx.x; slot < P; slot += blockDim.x) s.pop[slot] = s.tmp_pop[slot];
    __syncthreads();
    first = half;
  }
  if (blockIdx.x == 0 && threadIdx.x == 0) {
    result->motion = s.pop[0];
    result->cost = s.cost[0];
    result->count = s.count[0];
    result->generations = generation;
    result->evaluations = static_cast<unsigned long long>(P) + static_cast<unsigned long long>(generation) * (P - half);
  }
}

// Eq. 8-10 for explicit candidates (diagnostics): one block per candidate.
__global__ void evaluate_kernel(DeviceMap m, float clamp_sq, Corridor corridor, const Motion* cands, int n,
                                const float* ref, const float* cur, DeviceAccum* out) {
  const int e = blockIdx.x;
  if (e >= n) return;
  const WarpCoeffs w = warp_coeffs(m.grid, cands[e]);
  const CostAccum a = cost_range(ref, cur, m.valid4, m.grid, w, clamp_sq, m.cells, threadIdx.x, m.n_cells, blockDim.x,
                                 corridor);
  unsigned long long sse = a.sse, cnt = a.count;
  warp_sum(&sse, &cnt);
  if ((threadIdx.x & 31) == 0) {
    atomicAdd(&out[e].sse, sse);
    atomicAdd(&out[e].count, cnt);
  }
}

template <typename T>
struct DeviceBuffer {
  T* ptr = nullptr;
  std::size_t size = 0;
  void resize(std::size_t n, const char* what) {
    if (n == size) return;
    release();
    if (n > 0) check(cudaMalloc(reinterpret_cast<void**>(&ptr), n * sizeof(T)), what);
    size = n;
  }
  /// At least `n` elements: reallocated only to grow (evaluate's buffers, kept from call to call).
  void reserve(std::size_t n, const char* what) {
    if (n > size) resize(n, what);
  }
  void upload(const T* src, std::size_t n, cudaStream_t st, const char* what) {
    resize(n, what);
    if (n > 0) check(cudaMemcpyAsync(ptr, src, n * sizeof(T), cudaMemcpyHostToDevice, st), what);
  }
  void release() {
    if (ptr) cudaFree(ptr);
    ptr = nullptr;
    size = 0;
  }
  ~DeviceBuffer() { release(); }
};

template <typename T>
struct PinnedBuffer {
  T* ptr = nullptr;
  std::size_t size = 0;
  void resize(std::size_t n, const char* what) {
    if (n <= size) return;
    release();
    check(cudaMallocHost(reinterpret_cast<void**>(&ptr), n * sizeof(T)), what);
    size = n;
  }
  void release() {
    if (ptr) cudaFreeHost(ptr);
    ptr = nullptr;
    size = 0;
  }
  ~PinnedBuffer() { release(); }
};

/// A stream or an event the backend owns. Handles, not raw members: a constructor that threw after its
/// first create leaked what it had created (a half-built object's destructor never runs, its members' do).
template <typename H, cudaError_t (*Destroy)(H)>
struct CudaHandle {
  H h = nullptr;
  CudaHandle() = default;
  CudaHandle(const CudaHandle&) = delete;
  CudaHandle& operator=(const CudaHandle&) = delete;
  ~CudaHandle() { reset(); }
  void reset() {
    if (h) Destroy(h);
    h = nullptr;
  }
  operator H() const { return h; }
};
using StreamHandle = CudaHandle<cudaStream_t, cudaStreamDestroy>;
using EventHandle = CudaHandle<cudaEvent_t, cudaEventDestroy>;

/// Makes `device` the calling thread's current device and gives the caller's back on the way out. The
/// runtime's current device is per host thread: a backend call from a thread whose current device is
/// another queued its work there, on this backend's streams and buffers. `quiet` (the destructor's):
/// nothing thrown, a failure leaves the current device as it is.
class DeviceGuard {
 public:
  DeviceGuard(int device, bool quiet) {
    cudaError_t e = cudaGetDevice(&previous_);
    if (e == cudaSuccess && previous_ != device) {
      e = cudaSetDevice(device);
      restore_ = e == cudaSuccess;
    }
    error_ = e;
    if (e != cudaSuccess) {
      if (!quiet) check(e, "cudaSetDevice (the backend's device)");
      cudaGetLastError();
    }
  }
  /// What making the device current returned (quiet: the caller's to test).
  cudaError_t error() const { return error_; }
  ~DeviceGuard() {
    if (restore_ && cudaSetDevice(previous_) != cudaSuccess) cudaGetLastError();
  }
  DeviceGuard(const DeviceGuard&) = delete;
  DeviceGuard& operator=(const DeviceGuard&) = delete;

 private:
  int previous_ = 0;
  bool restore_ = false;
  cudaError_t error_ = cudaSuccess;
};

/// On the way out of a call that throws, waits for both streams: a copy still queued could read the
/// pinned staging buffer the next frame overwrites, or write a pinned result the next call reads. Their
/// own errors are dropped (the exception in flight says what failed).
class DrainOnThrow {
 public:
  DrainOnThrow(cudaStream_t a, cudaStream_t b) : a_(a), b_(b), in_flight_(std::uncaught_exceptions()) {}
  ~DrainOnThrow() {
    if (std::uncaught_exceptions() <= in_flight_) return;
    if (a_) cudaStreamSynchronize(a_);
    if (b_) cudaStreamSynchronize(b_);
    cudaGetLastError();
  }
  DrainOnThrow(const DrainOnThrow&) = delete;
  DrainOnThrow& operator=(const DrainOnThrow&) = delete;

 private:
  cudaStream_t a_;
  cudaStream_t b_;
  int in_flight_;
};

/// cudaFuncSetAttribute(ga_kernel, MaxDynamicSharedMemorySize) holds for the whole process (per device),
/// not per backend: each configure set its own size, so estimator A (population 1024, ~123 KB) configured
/// before B (population 64) had its limit lowered under it, and every later cooperative launch of A failed
/// (cudaErrorCooperativeLaunchTooLarge). The permitted size only grows: raised to the largest size any
/// backend on the device needs, never lowered; a larger permitted size changes nothing of a smaller launch
/// (each passes its own size, which sets its occupancy). Called with `device` current.
void permit_ga_smem(int device, std::size_t bytes) {
  static std::mutex mutex;
  static std::map<int, std::size_t> permitted;  // per device: the size set so far (0: not yet)
  const std::lock_guard<std::mutex> lock(mutex);
  std::size_t& now = permitted[device];
  if (bytes <= now) return;
  EGOGA_CK(cudaFuncSetAttribute(ga_kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, static_cast<int>(bytes)));
  now = bytes;
}

class CudaBackend final : public Backend {
 public:
  /// On CUDA device `device` (-1: the calling thread's current one). Its streams and events are created
  /// there, under a guard that gives the caller's current device back.
  explicit CudaBackend(int device) {
    if (device >= 0) {
      device_ = device;
    } else {
      EGOGA_CK(cudaGetDevice(&device_));
    }
    const DeviceGuard on(device_, false);
    try {
      cudaDeviceProp prop;
      EGOGA_CK(cudaGetDeviceProperties(&prop, device_));
      name_ = std::string("cuda:") + prop.name;
      sm_count_ = prop.multiProcessorCount;
      smem_optin_ = prop.sharedMemPerBlockOptin;
      if (!prop.cooperativeLaunch)
        throw BackendError("CUDA device " + std::string(prop.name) + " lacks cooperative launch");
      cudaFuncAttributes fa;
      EGOGA_CK(cudaFuncGetAttributes(&fa, ga_kernel));
      ga_static_smem_ = fa.sharedSizeBytes;
      EGOGA_CK(cudaStreamCreateWithFlags(&stream_.h, cudaStreamNonBlocking));
      EGOGA_CK(cudaStreamCreateWithFlags(&prefetch_stream_.h, cudaStreamNonBlocking));
      EGOGA_CK(cudaEventCreateWithFlags(&prefetch_done_.h, cudaEventDisableTiming));
    } catch (...) {  // what was created goes on its own device, as the destructor releases it
      prefetch_done_.reset();
      prefetch_stream_.reset();
      stream_.reset();
      throw;
    }
  }
  ~CudaBackend() override {
    // On the backend's device, after the queued work (a prefetch still runs after process returns; a
    // failed call may have left copies queued): freeing or destroying under it is undefined. Every device
    // and pinned buffer member is released below, inside the guard: a new one must be added to the list.
    const DeviceGuard on(device_, true);
    if (stream_) cudaStreamSynchronize(stream_);
    if (prefetch_stream_) cudaStreamSynchronize(prefetch_stream_);
    map_u_.release();
    map_v_.release();
    bev_.release();
    valid_.release();
    valid4_.release();
    for (int b = 0; b < 2; ++b) {
      img_[b].release();
      h_img_[b].release();
    }
    cells_.release();
    ref_slices_.release();
    lut_.release();
    accum_.release();
    eval_cands_.release();
    eval_accum_.release();
    stats_.release();
    result_.release();
    h_stats_.release();
    h_result_.release();
    prefetch_done_.reset();
    prefetch_stream_.reset();
    stream_.reset();
    cudaGetLastError();  // a destructor reports nothing: leave no error for the next call's check
  }

  std::string name() const override { return name_; }
  int cuda_device() const override { return device_; }

  void configure(const BevMap& map, const GaParams& params, const std::vector<Motion>& lut) override {
    const Call call(*this);
    // check_ga_params holds the kernel's own limits too: one block's shared copy of the population, sorted
    // by a bitonic network (a power of two up to 1024 candidates).
    check_ga_params(params);
    // The launch's shape first, and whether this card takes it, before anything of the backend changes.
    const int n_cells = static_cast<int>(map.cells.size());
    // One block per multiprocessor: each generation is latency-bound (one grid barrier), and the
    // fewer the blocks the cheaper the barrier; each block holds ~n_cells / SMs reference cells.
    int blocks = std::max(1, std::min(sm_count_, (n_cells + 31) / 32));
    // Benchmarks may override the block count (never more than can be co-resident, checked below).
    if (const char* env = std::getenv("EGOGA_CUDA_BLOCKS")) {
      const int b = std::atoi(env);
      if (b > 0) blocks = b;
    }
    const int slice = (n_cells + blocks - 1) / blocks;
    // Every block holds the population in shared memory, and its share of the reference cells there too
    // where they fit beside it. A larger grid (a fine bev.res, a large floor image, a card with few
    // multiprocessors) keeps the shares in global memory, read through the caches: slower, the same costs.
    // Benchmarks and tests may ask for global shares where shared would fit (EGOGA_CUDA_REF_GLOBAL=1).
    const char* ref_env = std::getenv("EGOGA_CUDA_REF_GLOBAL");
    const bool ref_global = (ref_env && std::strcmp(ref_env, "1") == 0) ||
                            ga_smem_bytes(params.population, slice) + ga_static_smem_ > smem_optin_;
    const std::size_t smem = ga_smem_bytes(params.population, ref_global ? 0 : slice);
    // Past the card's opt-in limit per block cudaFuncSetAttribute failed with a bare "invalid argument".
    if (smem + ga_static_smem_ > smem_optin_) {
      std::ostringstream s;
      s << "the CUDA backend's search does not fit " << name_.substr(5) << ": a population of "
        << params.population << " needs " << smem + ga_static_smem_
        << " bytes of shared memory a block, the card allows " << smem_optin_
        << " (sharedMemPerBlockOptin): use a smaller ga.population, or the CPU backend (device='cpu')";
      throw BackendError(s.str());
    }
    permit_ga_smem(device_, smem);
    // Occupancy at this launch's own size (the permitted size may be larger: another backend's).
    int per_sm = 0;
    EGOGA_CK(cudaOccupancyMaxActiveBlocksPerMultiprocessor(&per_sm, ga_kernel, kThreads, smem));
    if (per_sm < 1) throw BackendError("the GA kernel does not fit on this CUDA device");
    if (blocks > per_sm * sm_count_) throw BackendError("EGOGA_CUDA_BLOCKS exceeds the co-resident block limit");
    blocks_ = blocks;
    smem_bytes_ = smem;
    ref_global_ = ref_global;
    map_ = map;
    params_ = params;
    const std::size_t n = static_cast<std::size_t>(map.grid.rows) * map.grid.cols;
    map_u_.upload(map.map_u.data(), map.map_u.size(), stream_, "upload BEV map");
    valid_.upload(map.valid.data(), map.valid.size(), stream_, "upload BEV mask");
    valid4_.upload(map.valid4.data(), map.valid4.size(), stream_, "upload BEV mask");
    cells_.upload(map.cells.data(), map.cells.size(), stream_, "upload BEV cells");
    lut_.upload(lut.data(), lut.size(), stream_, "upload LUT");
    lut_size_ = static_cast<int>(lut.size());
    bev_.resize(kSlots * n, "allocate BEVs");
    EGOGA_CK(cudaMemsetAsync(bev_.ptr, 0, kSlots * n * sizeof(float), stream_));
    ref_slices_.resize(ref_global ? 3 * static_cast<std::size_t>(blocks) * slice : 0, "allocate reference slices");
    accum_.resize(3 * static_cast<std::size_t>(params.population), "allocate accumulators");
    EGOGA_CK(cudaMemsetAsync(accum_.ptr, 0, accum_.size * sizeof(DeviceAccum), stream_));
    stats_.resize(kSlots, "allocate statistics");
    EGOGA_CK(cudaMemsetAsync(stats_.ptr, 0, kSlots * sizeof(StatsAccum), stream_));
    result_.resize(1, "allocate result");
    h_stats_.resize(1, "pinned statistics");
    h_result_.resize(1, "pinned result");
    for (int b = 0; b < 2; ++b) {
      img_[b].resize(static_cast<std::size_t>(map.image_width) * map.image_height, "allocate frame");
      h_img_[b].resize(static_cast<std::size_t>(map.image_width) * map.image_height, "pinned frame");
    }
    dm_.map_u = map_u_.ptr;
    dm_.map_v = map_v_.ptr;
    dm_.valid = valid_.ptr;
    dm_.valid4 = valid4_.ptr;
    dm_.cells = cells_.ptr;
    dm_.n = static_cast<int>(n);
    dm_.n_cells = n_cells;
    dm_.taps = map.taps;
    dm_.grid = map.grid;
    dm_.img_w = map.image_width;
    dm_.img_h = map.image_height;
    // Only the image rows the map samples travel (KITTI: the road below the horizon, ~40 %): the
    // device map's v is shifted by the first row. The band spans the valid cells' taps only: an invalid
    // cell keeps v = 0 in the map and is never resampled (bev_kernel skips it), and counted it started
    // every band at row 0. Bit-identical to the host's BEV: 0 <= row0 <= v < 2^24, so ulp(v) <= 1 and
    // the integer row0 is a multiple of it, as is v - row0 (no larger than v): v - row0 is exact. Then
    // int(v - row0) = int(v) - row0; sample_u8's clamp to the band's last row pair, row1 - 1 - row0,
    // picks the host's row (row1 = h - 1, the host's own clamp, or int(vmax) + 1 > int(v), where neither
    // clamps); and its weight (v - row0) - (v0 - row0) is v - v0, exact alike. An invalid cell's shifted
    // v (-row0) is never read.
    {
      const std::size_t cells = map.valid.size();
      float vmin = static_cast<float>(map.image_height - 1), vmax = 0.0f;
      for (std::size_t k = 0; k < map.map_v.size(); ++k) {
        if (!map.valid[k % cells]) continue;  // tap t of cell i at [t * cells + i]
        vmin = std::min(vmin, map.map_v[k]);
        vmax = std::max(vmax, map.map_v[k]);
      }
      row0_ = std::max(0, static_cast<int>(vmin));
      row1_ = std::min(map.image_height - 1, static_cast<int>(vmax) + 1);
      if (row1_ - row0_ + 1 < 2) row1_ = std::min(map.image_height - 1, row0_ + 1);
      if (row1_ - row0_ + 1 < 2) row0_ = std::max(0, row1_ - 1);
      std::vector<float> v_shifted(map.map_v.size());
      for (std::size_t i = 0; i < v_shifted.size(); ++i) v_shifted[i] = map.map_v[i] - static_cast<float>(row0_);
      map_v_.upload(v_shifted.data(), v_shifted.size(), stream_, "upload BEV map");
      EGOGA_CK(cudaStreamSynchronize(stream_));  // v_shifted is a local
      dm_.img_h = row1_ - row0_ + 1;
      dm_.map_v = map_v_.ptr;
    }
    EGOGA_CK(cudaStreamSynchronize(stream_));
  }

  FrameStats load_frame(const ImageView& image, int slot) override {
    const Call call(*this);
    enqueue_frame(image, slot, stream_, 0);
    EGOGA_CK(cudaMemcpyAsync(h_stats_.ptr, stats_.ptr + slot, sizeof(StatsAccum), cudaMemcpyDeviceToHost, stream_));
    EGOGA_CK(cudaStreamSynchronize(stream_));
    return finish_stats(*h_stats_.ptr);
  }

  SearchResult search(int ref_slot, int cur_slot, const Motion& prior, std::uint32_t frame,
                      const SearchControl& control) override {
    const Call call(*this);
    check_slot(ref_slot);
    check_slot(cur_slot);
    enqueue_search(ref_slot, cur_slot, 0.0, prior, control, frame, -1.0, true);
    EGOGA_CK(cudaMemcpyAsync(h_result_.ptr, result_.ptr, sizeof(DeviceResult), cudaMemcpyDeviceToHost, stream_));
    EGOGA_CK(cudaStreamSynchronize(stream_));
    return to_search_result(*h_result_.ptr);
  }

  // The fused step: upload + BEV + textureless test + search, one synchronisation; the next
  // frame is copied, uploaded and resampled on a second stream while the search runs.
  StepResult process(const StepRequest& q) override {
    const Call call(*this);
    check_slot(q.slot);
    if (q.uploaded) {
      // Resampled by the previous step on the prefetch stream: order the search after it.
      EGOGA_CK(cudaStreamWaitEvent(stream_, prefetch_done_, 0));
    } else {
      enqueue_frame(q.image, q.slot, stream_, 0);
    }
    const bool has_ref = q.ref_slot >= 0;
    if (has_ref) {
      check_slot(q.ref_slot);
      enqueue_search(q.ref_slot, q.slot, q.ref_std, q.prior, q.control, q.frame, q.min_texture_std, true);
      EGOGA_CK(cudaMemcpyAsync(h_result_.ptr, result_.ptr, sizeof(DeviceResult), cudaMemcpyDeviceToHost, stream_));
    }
    EGOGA_CK(cudaMemcpyAsync(h_stats_.ptr, stats_.ptr + q.slot, sizeof(StatsAccum), cudaMemcpyDeviceToHost, stream_));
    if (q.next != nullptr) {
      check_slot(q.next_slot);
      // The previous prefetch read the staging buffer long ago; make sure before reusing it.
      EGOGA_CK(cudaEventSynchronize(prefetch_done_));
      enqueue_frame(*q.next, q.next_slot, prefetch_stream_, 1);
      EGOGA_CK(cudaEventRecord(prefetch_done_, prefetch_stream_));
    }
    EGOGA_CK(cudaStreamSynchronize(stream_));
    StepResult r;
    r.stats = finish_stats(*h_stats_.ptr);
    if (!has_ref) return r;
    r.textureless = textureless_pair(r.stats.stddev, q.ref_std, q.min_texture_std);
    r.searched = h_result_.ptr->generations >= 0;
    if (r.searched) r.search = to_search_result(*h_result_.ptr);
    return r;
  }

  std::vector<double> evaluate(int ref_slot, int cur_slot, const std::vector<Motion>& candidates,
                               std::vector<std::uint32_t>* overlap, const Corridor& corridor) override {
    const Call call(*this);
    check_slot(ref_slot);
    check_slot(cur_slot);
    SearchControl control;
    control.corridor = corridor;
    Corridor used;
    const GaParams params = search_params(params_, map_, control, &used);
    const int n = static_cast<int>(candidates.size());
    std::vector<double> cost(candidates.size(), kInvalidCost);
    if (overlap) overlap->assign(candidates.size(), 0u);
    if (n == 0) return cost;
    // Buffers kept from call to call, grown on demand: a cudaMalloc and cudaFree a call (the speed gate's
    // scans call this every refused pair) each synchronise the device, and can fail mid-stream.
    eval_cands_.reserve(candidates.size(), "allocate candidates");
    eval_accum_.reserve(candidates.size(), "allocate accumulators");
    EGOGA_CK(cudaMemcpyAsync(eval_cands_.ptr, candidates.data(), candidates.size() * sizeof(Motion),
                             cudaMemcpyHostToDevice, stream_));
    EGOGA_CK(cudaMemsetAsync(eval_accum_.ptr, 0, candidates.size() * sizeof(DeviceAccum), stream_));
    launch(evaluate_kernel, n, stream_, "evaluate_kernel launch", dm_, params.clamp_sq, used, eval_cands_.ptr, n,
           bev_.ptr + ref_slot * dm_.n, bev_.ptr + cur_slot * dm_.n, eval_accum_.ptr);
    std::vector<DeviceAccum> h(candidates.size());
    EGOGA_CK(cudaMemcpyAsync(h.data(), eval_accum_.ptr, h.size() * sizeof(DeviceAccum), cudaMemcpyDeviceToHost,
                             stream_));
    EGOGA_CK(cudaStreamSynchronize(stream_));
    for (int i = 0; i < n; ++i) {
      CostAccum a;
      a.sse = h[i].sse;
      a.count = static_cast<std::uint32_t>(h[i].count);
      cost[i] = finish_cost(a, params.min_count);
      if (overlap) (*overlap)[i] = a.count;
    }
    return cost;
  }

  std::vector<float> bev(int slot) const override {
    const Call call(*this);
    check_slot(slot);
    std::vector<float> out(static_cast<std::size_t>(dm_.n));
    // On stream_, after the prefetch: a plain cudaMemcpy runs on the legacy default stream, which the
    // non-blocking streams do not order against, so it could read a slot a queued BEV kernel still writes.
    EGOGA_CK(cudaStreamWaitEvent(stream_, prefetch_done_, 0));
    EGOGA_CK(cudaMemcpyAsync(out.data(), bev_.ptr + slot * dm_.n, out.size() * sizeof(float), cudaMemcpyDeviceToHost,
                             stream_));
    EGOGA_CK(cudaStreamSynchronize(stream_));
    return out;
  }

  void quiesce() override {
    const Call call(*this);
    EGOGA_CK(cudaStreamSynchronize(stream_));
    EGOGA_CK(cudaStreamSynchronize(prefetch_stream_));
  }

 private:
  /// The scope of every call that touches CUDA: the backend's device current (DeviceGuard), and both
  /// streams drained if the call throws (DrainOnThrow), before the caller's device is given back.
  struct Call {
    explicit Call(const CudaBackend& b) : device(b.device_, false), drain(b.stream_, b.prefetch_stream_) {}
    DeviceGuard device;
    DrainOnThrow drain;
  };

  static void check_slot(int slot) {
    if (slot < 0 || slot >= kSlots) throw BackendError("BEV slot must be 0, 1 or 2");
  }

  static SearchResult to_search_result(const DeviceResult& d) {
    SearchResult r;
    r.motion = d.motion;
    r.cost = d.cost;
    r.overlap = d.count;
    r.generations = d.generations;
    r.evaluations = d.evaluations;
    return r;
  }

  // Stage the 8-bit frame in pinned buffer `buf` (0: main, 1: prefetch), upload it, resample it
  // into `slot` on stream `st` (no sync).
  void enqueue_frame(const ImageView& image, int slot, cudaStream_t st, int buf) {
    check_slot(slot);
    check_frame(image, map_);
    const std::size_t w = static_cast<std::size_t>(image.width);
    const int rows = row1_ - row0_ + 1;
    const std::uint8_t* src = image.data + static_cast<std::size_t>(row0_) * image.stride;
    std::uint8_t* staging = h_img_[buf].ptr;
    if (static_cast<std::size_t>(image.stride) == w) {
      std::memcpy(staging, src, w * rows);
    } else {
      for (int r = 0; r < rows; ++r) std::memcpy(staging + r * w, src + static_cast<std::size_t>(r) * image.stride, w);
    }
    EGOGA_CK(cudaMemcpyAsync(img_[buf].ptr, staging, w * rows, cudaMemcpyHostToDevice, st));
    EGOGA_CK(cudaMemsetAsync(stats_.ptr + slot, 0, sizeof(StatsAccum), st));
    const int blocks = std::min((dm_.n + kThreads - 1) / kThreads, 4 * sm_count_);
    launch(bev_kernel, blocks, st, "bev_kernel launch", img_[buf].ptr, image.width, dm_, bev_.ptr + slot * dm_.n,
           stats_.ptr + slot);
  }

  void enqueue_search(int ref_slot, int cur_slot, double ref_std, const Motion& prior, const SearchControl& control,
                      std::uint32_t frame, double min_texture_std, bool has_ref) {
    DeviceMap m = dm_;
    SearchArgs a;
    a.p = search_params(params_, map_, control, &a.corridor);
    a.lut = lut_.ptr;
    a.lut_size = lut_size_;
    a.prior = prior;
    a.frame = frame;
    a.ref = bev_.ptr + ref_slot * dm_.n;
    a.cur = bev_.ptr + cur_slot * dm_.n;
    a.cur_stats = stats_.ptr + cur_slot;
    a.ref_std = ref_std;
    a.min_texture_std = min_texture_std;
    a.has_ref = has_ref ? 1 : 0;
    a.ref_slices = ref_global_ ? ref_slices_.ptr : nullptr;
    DeviceAccum* accum = accum_.ptr;
    DeviceResult* result = result_.ptr;
    void* args[] = {&m, &a, &accum, &result};
    EGOGA_CK(cudaMemsetAsync(accum_.ptr, 0, accum_.size * sizeof(DeviceAccum), stream_));
    // The cooperative launch returns its own failure (a cudaGetLastError after it read any stale one).
    EGOGA_CK(cudaLaunchCooperativeKernel(reinterpret_cast<void*>(ga_kernel), dim3(blocks_), dim3(kThreads), args,
                                         smem_bytes_, stream_));
  }

  int device_ = 0;
  int sm_count_ = 0;
  int blocks_ = 1;
  std::size_t smem_bytes_ = 0;
  bool ref_global_ = false;         // the reference slices in global memory (ref_slices_), not shared
  std::size_t smem_optin_ = 0;      // the card's shared memory a block, opted in (sharedMemPerBlockOptin)
  std::size_t ga_static_smem_ = 0;  // ga_kernel's static shared memory, on top of the dynamic
  std::string name_;
  StreamHandle stream_;           // searches, and frames not prefetched
  StreamHandle prefetch_stream_;  // the next frame's upload and BEV, during a search
  EventHandle prefetch_done_;
  BevMap map_;
  GaParams params_;
  DeviceMap dm_{};
  int lut_size_ = 0;
  int row0_ = 0;  // first and last image rows the BEV map samples (the uploaded band)
  int row1_ = 0;
  DeviceBuffer<float> map_u_, map_v_, bev_;
  DeviceBuffer<std::uint8_t> valid_, valid4_;
  DeviceBuffer<std::uint8_t> img_[2];  // main and prefetch copies of the uploaded band
  DeviceBuffer<std::int32_t> cells_;
  DeviceBuffer<float> ref_slices_;  // the blocks' reference slices where shared memory cannot hold them
  DeviceBuffer<Motion> lut_;
  DeviceBuffer<DeviceAccum> accum_;
  DeviceBuffer<Motion> eval_cands_;        // evaluate's candidates and accumulators (grown on demand)
  DeviceBuffer<DeviceAccum> eval_accum_;
  DeviceBuffer<StatsAccum> stats_;
  DeviceBuffer<DeviceResult> result_;
  PinnedBuffer<StatsAccum> h_stats_;
  PinnedBuffer<DeviceResult> h_result_;
  PinnedBuffer<std::uint8_t> h_img_[2];
};

}  // namespace

int visible_cuda_devices() {
  int n = 0;
  if (cudaGetDeviceCount(&n) != cudaSuccess) {
    cudaGetLastError();
    return 0;
  }
  return n;
}

bool cuda_device_usable(std::string* why, int ordinal) {
  int n = 0;
  cudaError_t e = cudaGetDeviceCount(&n);
  if (e != cudaSuccess) {
    if (why) *why = std::string("no usable CUDA device (") + cudaGetErrorString(e) + ")";
    cudaGetLastError();  // clear the sticky-free error state
    return false;
  }
  if (n == 0) {
    if (why) *why = "no CUDA device is visible";
    return false;
  }
  // What the backend's constructor needs of the current device (the one it takes): a device counted but
  // without a kernel image for its architecture, or without cooperative launch, made has_cuda() true and
  // device='auto' pick a backend that then failed.
  int device = ordinal;
  cudaFuncAttributes fa;
  if (device < 0) e = cudaGetDevice(&device);
  if (e == cudaSuccess && device >= n) e = cudaErrorInvalidDevice;
  // The kernel's attributes are the current device's: asked on the one the backend will take.
  std::optional<DeviceGuard> on;
  if (e == cudaSuccess) {
    on.emplace(device, true);
    e = on->error();
    if (e == cudaSuccess) e = cudaFuncGetAttributes(&fa, ga_kernel);
  }
  if (e != cudaSuccess) {
    if (why)
      *why = "CUDA device " + std::to_string(device) + " cannot run egoga's kernels (" + cudaGetErrorName(e) + ": " +
             cudaGetErrorString(e) + "; is the card's architecture in the build's CMAKE_CUDA_ARCHITECTURES?)";
    cudaGetLastError();
    return false;
  }
  int cooperative = 0;
  e = cudaDeviceGetAttribute(&cooperative, cudaDevAttrCooperativeLaunch, device);
  if (e != cudaSuccess || !cooperative) {
    if (why) *why = "the CUDA device lacks cooperative launch (the GA search is one cooperative kernel)";
    cudaGetLastError();
    return false;
  }
  return true;
}

std::unique_ptr<Backend> make_cuda_backend(int device) { return std::make_unique<CudaBackend>(device); }

}  // namespace egoga
