// Backend selection: CPU always, CUDA when compiled in and a device is usable.

#include <cmath>
#include <string>

#include "egoga/backend.hpp"
#include "egoga/errors.hpp"

namespace egoga {

#if defined(EGOGA_WITH_CUDA)
// Defined in cpp/cuda/cuda_backend.cu.
std::unique_ptr<Backend> make_cuda_backend(int device);
bool cuda_device_usable(std::string* why, int device = -1);
int visible_cuda_devices();
#endif

namespace {

[[noreturn]] void fail(const std::string& what) { throw ConfigError(what); }

bool finite_nonneg(float v) { return std::isfinite(v) && v >= 0.0f; }

}  // namespace

void check_ga_params(const GaParams& p) {
  if (p.population < 4 || p.population > 1024 || (p.population & (p.population - 1)) != 0)
    fail("ga.population must be a power of two in [4, 1024] (2^alpha), got " + std::to_string(p.population));
  if (p.max_iter < 0 || p.max_iter > 100000) fail("ga.max_iter must be in [0, 100000]");
  if (!std::isfinite(p.cost_threshold) || p.cost_threshold < 0.0) fail("ga.cost_threshold must be finite and >= 0");
  if (p.stall_generations < 0) fail("ga.stall_generations must be >= 0");
  if (!std::isfinite(p.stall_rel_tol) || p.stall_rel_tol < 0.0 || p.stall_rel_tol >= 1.0)
    fail("ga.stall_rel_tol must be in [0, 1)");
  if (p.prior_seeds < 1 || p.prior_seeds > p.population) fail("ga.prior_seeds must be in [1, population]");
  for (const Motion* m : {&p.seed_sigma, &p.mutation_sigma})
    if (!finite_nonneg(m->dx) || !finite_nonneg(m->dy) || !finite_nonneg(m->dtheta))
      fail("ga.seed_sigma and ga.mutation_sigma must be finite and >= 0");
  for (const PlaneSigma* m : {&p.plane_seed_sigma, &p.plane_mutation_sigma})
    if (!finite_nonneg(m->pitch) || !finite_nonneg(m->dpitch) || !finite_nonneg(m->roll) || !finite_nonneg(m->droll))
      fail("ga.plane_seed_sigma and ga.plane_mutation_sigma must be finite and >= 0");
  if (!(p.mutation_decay > 0.0f && p.mutation_decay <= 1.0f)) fail("ga.mutation_decay must be in (0, 1]");
  if (!(p.mutation_min_scale >= 0.0f && p.mutation_min_scale <= 1.0f)) fail("ga.mutation_min_scale must be in [0, 1]");
  if (!(p.crossover_rate >= 0.0f && p.crossover_rate <= 1.0f)) fail("ga.crossover_rate must be in [0, 1]");
  if (!(std::isfinite(p.clamp_sq) && p.clamp_sq > 0.0f)) fail("the squared residual clamp must be finite and > 0");
  if (!(std::isfinite(p.lut_scale) && p.lut_scale > 0.0f)) fail("lut_scale must be finite and > 0");
}

GaParams search_params(const GaParams& base, const BevMap& map, const SearchControl& c, Corridor* corridor) {
  GaParams p = base;
  p.locked = c.locked;
  p.lut_scale = c.lut_scale;
  *corridor = c.corridor;
  if (!(corridor->half_width > 0.0f)) return p;
  // Count the corridor's cells row by row: x is fixed along a row, so the test is an interval of
  // (y - centre)^2, with no square root per cell (this runs on the host for every search, also where
  // the GPU's search takes half a millisecond). The circle is in_corridor's (corridor_centre_y). Only
  // the minimum overlap and the off switch below depend on the count, so the cells within rounding of
  // the edge may fall either way here (in_corridor decides the cost).
  const std::size_t n = map.cells.size();
  const BevGrid& g = map.grid;
  const double kappa = static_cast<double>(corridor->kappa);
  const double w = static_cast<double>(corridor->half_width);
  const bool straight = !(kappa > 1e-4 || kappa < -1e-4);
  const double rc = straight ? 0.0 : 1.0 / kappa;
  const double b = straight ? 0.0 : static_cast<double>(corridor->lever);
  const double yc = straight ? 0.0 : corridor_centre_y(rc, b);
  const double arc = rc > 0.0 ? rc : -rc;
  const double inner = arc - w > 0.0 ? arc - w : 0.0;
  std::size_t inside = 0;
  const double res = static_cast<double>(g.res);
  std::int64_t row_begin = 0, row_end = 0;  // the cells of the current row: [row_begin, row_end)
  double lo = 0.0, hi = 0.0;
  for (const std::int32_t cell : map.cells) {  // row-major, ascending
    if (cell >= row_end) {
      const std::int64_t r = cell / g.cols;
      row_begin = r * g.cols;
      row_end = row_begin + g.cols;
      const double x = static_cast<double>(g.x_max) - (static_cast<double>(r) + 0.5) * res;
      const double xb = x + b;
      lo = straight ? -w : inner * inner - xb * xb;
      hi = straight ? w : (arc + w) * (arc + w) - xb * xb;
    }
    const double y = static_cast<double>(g.y_max) - (static_cast<double>(cell - row_begin) + 0.5) * res;
    const double dy = y - yc;
    const double v = straight ? y : dy * dy;
    inside += (v >= lo && v <= hi) ? 1u : 0u;
  }
  // The path leaves the grid (a corridor under a quarter of its cells): the whole grid rather than a
  // sliver of it, where the bend is wide (a ramp at speed, whose sliver is smooth asphalt while the grid
  // ahead is still road). A turn as sharp as tight_kappa keeps its sliver: there the grid ahead lies
  // across the junction (the far kerb, parked cars, house fronts), which stands above the road and
  // moves faster than it on the BEV (docs/ARCHITECTURE.md, the corridor).
  const bool tight = corridor->tight_kappa > 0.0f && (kappa >= corridor->tight_kappa || -kappa >= corridor->tight_kappa);
  const bool keep = tight && static_cast<double>(inside) >= kTightCorridorMinShare * static_cast<double>(n);
  if (4 * inside < n && !keep) {
    *corridor = Corridor{};
    return p;
  }
  const double need = std::ceil(static_cast<double>(base.min_count) * static_cast<double>(inside) /
                                static_cast<double>(n > 0 ? n : 1));
  p.min_count = static_cast<std::uint32_t>(need < 1.0 ? 1.0 : need);
  return p;
}

bool built_with_cuda() {
#if defined(EGOGA_WITH_CUDA)
  return true;
#else
  return false;
#endif
}

bool has_cuda() {
#if defined(EGOGA_WITH_CUDA)
  std::string why;
  return cuda_device_usable(&why);
#else
  return false;
#endif
}

int cuda_device_count() {
#if defined(EGOGA_WITH_CUDA)
  return visible_cuda_devices();
#else
  return 0;
#endif
}

std::unique_ptr<Backend> make_backend(Device device, std::string* note, int cuda_device) {
  if (device == Device::kCpu) return make_cpu_backend();
  const std::string asked = cuda_device >= 0 ? "cuda:" + std::to_string(cuda_device) : std::string("cuda");
#if defined(EGOGA_WITH_CUDA)
  std::string why;
  if (cuda_device >= 0) {
    // Where no card is visible at all, cuda_device_usable below says why (no driver, none installed, ...).
    const int n = visible_cuda_devices();
    if (n > 0 && cuda_device >= n)
      throw BackendError("device='" + asked + "' requested, but CUDA device " + std::to_string(cuda_device) +
                         " is not visible: " + std::to_string(n) + (n == 1 ? " is" : " are") + " (ordinals 0.." +
                         std::to_string(n - 1) + "; CUDA_VISIBLE_DEVICES sets which)");
  }
  if (cuda_device_usable(&why, cuda_device)) {
    try {
      return make_cuda_backend(cuda_device);
    } catch (const BackendError& e) {
      if (device == Device::kCuda) throw;
      why = e.what();  // device=auto: fall back to the CPU below
    }
  }
#else
  const std::string why =
      "egoga was built without the CUDA backend (no CUDA toolkit at build time, or EGOGA_WITH_CUDA=OFF)";
#endif
  if (device == Device::kCuda) throw BackendError("device='" + asked + "' requested but " + why);
  if (note) *note = why;
  return make_cpu_backend();
}

}  // namespace egoga
