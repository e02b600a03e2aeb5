#pragma once
/// The compute-backend interface: BEV resampling of each frame and the GA search of each pair.
/// The CPU implementation always exists; the CUDA one is compiled when the toolkit is found.

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "egoga/camera.hpp"
#include "egoga/cost.hpp"
#include "egoga/ga_ops.hpp"
#include "egoga/types.hpp"

namespace egoga {

using std::sqrt;

/// Which backend to use: `kAuto` picks CUDA when a device is usable, else the CPU.
enum class Device : int { kAuto = 0, kCpu = 1, kCuda = 2 };

/// Texture statistics of one BEV, over its valid cells (grey levels).
struct FrameStats {
  double mean = 0.0;
  double stddev = 0.0;
};

/// Outcome of one GA search.
struct SearchResult {
  Motion motion;                  ///< best candidate
  double cost = 1.0e300;          ///< its MSE (grey levels^2), 1e300 if no candidate overlapped
  std::uint32_t overlap = 0;      ///< its overlap in cells
  int generations = 0;            ///< generations run after the seed
  std::uint64_t evaluations = 0;  ///< candidate evaluations (warp + MSE) performed
};

/// Sentinel cost of a candidate below the minimum overlap.
constexpr double kInvalidCost = 1.0e300;

/// Statistics accumulator of a BEV (fixed point, 1/16 grey level: order-independent).
struct StatsAccum {
  std::uint64_t s1 = 0;
  std::uint64_t s2 = 0;
  std::uint64_t n = 0;
};

/// Adds one BEV value to `a` (shared by the CPU loop and the CUDA kernel).
EGOGA_HD void accumulate_stat(float v, StatsAccum* a) {
  const std::uint64_t q = static_cast<std::uint64_t>(v * 16.0f + 0.5f);
  a->s1 += q;
  a->s2 += q * q;
  a->n += 1u;
}

/// Mean and standard deviation of an accumulator (shared: the CUDA kernel takes the same
/// textureless decision as the host).
EGOGA_HD FrameStats finish_stats(const StatsAccum& a) {
  FrameStats s;
  if (a.n == 0) return s;
  const double n = static_cast<double>(a.n);
  const double m = static_cast<double>(a.s1) / n;
  const double var = static_cast<double>(a.s2) / n - m * m;
  s.mean = m / 16.0;
  s.stddev = sqrt(var > 0.0 ? var : 0.0) / 16.0;
  return s;
}

/// Per-search controls that the odometry step derives from its prior.
struct SearchControl {
  std::uint32_t locked = 0u;  ///< LockedGenes: rotation genes measured outside, kept from the prior
  Corridor corridor;          ///< the reference cells the cost runs over (half_width 0: all)
  float lut_scale = 1.0f;     ///< the LUT's motions seed this search times this (GaParams::lut_scale)
};

/// Throws ConfigError unless `p` is a search the operators can run: GaConfig::check's rules for the
/// fields it shares with GaConfig (population a power of two in [4, 1024], prior_seeds in [1, population],
/// ...), clamp_sq and lut_scale finite and positive. GaConfig::check and every Backend::configure call
/// it: unchecked, a population of 0 dereferenced null, 1 read freed memory and -4 threw std::length_error.
void check_ga_params(const GaParams& p);

/// The least share of the grid's cells a tight turn's corridor (Corridor::tight_kappa) keeps; below it
/// the whole grid is used. 3 %, 480 of KITTI's 16 000 cells: a turn of about 6 m radius, the arc 5-8 m
/// ahead.
constexpr double kTightCorridorMinShare = 0.03;

/// The parameters of one search: `base` with `c.locked`, and the minimum overlap scaled to the
/// cells of the corridor. A corridor holding under a quarter of the grid's cells (the path leaves
/// the grid) is switched off in `*corridor`, unless its turn is as sharp as its tight_kappa and it
/// holds kTightCorridorMinShare of them.
GaParams search_params(const GaParams& base, const BevMap& map, const SearchControl& c, Corridor* corridor);

/// Number of BEV slots of a backend: the reference, the current and the next (prefetched) frame.
constexpr int kSlots = 3;

/// One odometry step asked of a backend (Backend::process).
struct StepRequest {
  ImageView image;                  ///< the new frame
  int slot = 0;                     ///< BEV slot it goes into
  bool uploaded = false;            ///< it is already in `slot` (the previous step's `next`)
  int ref_slot = -1;                ///< slot of the previous frame; -1 for the first frame
  double ref_std = 0.0;             ///< texture std of the previous frame (grey levels)
  Motion prior;                     ///< constant-velocity prior (seeds, fallback)
  SearchControl control;            ///< locked genes and the corridor of this search
  std::uint32_t frame = 0;          ///< frame index (Philox counter)
  double min_texture_std = 0.0;     ///< textureless threshold
  const ImageView* next = nullptr;  ///< the frame after this one, to resample ahead (may be null)
  int next_slot = -1;               ///< its slot
};

/// The textureless rule of a pair: either frame's BEV std below the threshold (shared by the host
/// step and the CUDA kernel, which skips the search on the same decision).
EGOGA_HD bool textureless_pair(double cur_std, double ref_std, double min_texture_std) {
  return cur_std < min_texture_std || ref_std < min_texture_std;
}

/// Outcome of one odometry step of a backend (Backend::process).
struct StepResult {
  FrameStats stats;          ///< texture statistics of the new frame's BEV
  bool textureless = false;  ///< the new or the reference frame is below min_texture_std
  bool searched = false;     ///< a search ran (a reference existed and both frames had texture)
  SearchResult search;       ///< its outcome when searched
};

/// A compute backend. It holds two BEV slots (the previous and the current frame) and the
/// search state; an Odometry owns one.
class Backend {
 public:
  virtual ~Backend() = default;
  /// "cpu" or "cuda:<device name>".
  virtual std::string name() const = 0;
  /// The CUDA device ordinal the backend runs on; -1 for the CPU.
  virtual int cuda_device() const { return -1; }
  /// Set the camera's BEV map, the search parameters and the LUT (eq. 6 entries).
  virtual void configure(const BevMap& map, const GaParams& params, const std::vector<Motion>& lut) = 0;
  /// Resample an 8-bit frame into BEV slot `slot` (0 or 1); returns the BEV's texture statistics.
  virtual FrameStats load_frame(const ImageView& image, int slot) = 0;
  /// Eq. 7-14: GA search for the motion from the frame in `ref_slot` to the frame in `cur_slot`.
  /// `control`: genes that stay the prior's (GaParams::locked) and the cost's corridor.
  virtual SearchResult search(int ref_slot, int cur_slot, const Motion& prior, std::uint32_t frame,
                              const SearchControl& control) = 0;
  /// Eq. 10 for explicit candidates (diagnostics, tests): the MSE of each, kInvalidCost below the
  /// minimum overlap; `overlap` (if not null) receives each candidate's overlap in cells. Over the
  /// cells of `corridor` (default: all), with the minimum overlap scaled as a search scales it.
  virtual std::vector<double> evaluate(int ref_slot, int cur_slot, const std::vector<Motion>& candidates,
                                       std::vector<std::uint32_t>* overlap, const Corridor& corridor) = 0;
  /// A copy of BEV slot `slot` (row-major, grid.rows x grid.cols, 0 in invalid cells).
  virtual std::vector<float> bev(int slot) const = 0;
  /// One odometry step (see StepRequest). The base version calls load_frame and search (and
  /// load_frame for the next frame); the CUDA backend fuses them into one stream sequence with a
  /// single host synchronisation, and uploads and resamples the next frame while the search runs.
  virtual StepResult process(const StepRequest& q);
  /// Waits until none of the backend's work is queued or running (Odometry::reset): the CUDA backend's
  /// prefetch of the next frame runs on after process returns. The CPU backend has none.
  virtual void quiesce() {}

 protected:
  FrameStats slot_stats_[kSlots];  ///< statistics of the frame resampled into each slot
};

/// Eq. 11 selection order of a population: indices sorted by (cost, position), best first. The
/// CUDA backend's on-device sort produces the same order.
std::vector<int> selection_order(const std::vector<double>& cost);

/// True when the library was built with CUDA and at least one device is usable.
bool has_cuda();

/// The number of CUDA devices visible to the process (0 without the CUDA backend or a driver).
int cuda_device_count();

/// True when the library was built with the CUDA backend (a device may still be absent).
bool built_with_cuda();

/// Make a backend on CUDA device `cuda_device` (-1: the calling thread's current one; see
/// OdometryConfig::cuda_device). For kAuto without a usable CUDA device, returns the CPU backend and
/// writes the reason into `note` (if not null). For kCuda without one, throws BackendError; in a build
/// with the CUDA backend so does a cuda_device past the visible cards, for kAuto too (a card named and
/// absent is no reason to run on the CPU).
std::unique_ptr<Backend> make_backend(Device device, std::string* note, int cuda_device = -1);

/// Make the CPU backend (std::thread or OpenMP parallel over candidates).
std::unique_ptr<Backend> make_cpu_backend();

/// Resample an 8-bit frame onto `map`'s BEV on the host (bev_cell_value over the valid cells; OpenMP
/// when available) and return the BEV's texture statistics; `out` (if not null) receives the BEV,
/// row-major, 0 in invalid cells, and must hold grid.rows x grid.cols values. The CPU backend's
/// load_frame. Throws FrameError unless the frame has `map`'s camera size.
FrameStats resample_bev(const BevMap& map, const ImageView& image, float* out);

}  // namespace egoga
