// Backend selection: CPU always, CUDA when compiled in and a device is usable.

#include <cmath>
#include <string>

#include "egoga/backend.hpp"
#include "egoga/errors.hpp"

namespace egoga {

#if defined(EGOGA_WITH_CUDA)
// Defined in cpp/cuda/cuda_backend.cu.
std::unique_ptr<Backend> make_cuda_backend();
bool cuda_device_usable(std::string* why);
#endif

GaParams search_params(const GaParams& base, const BevMap& map, const SearchControl& c, Corridor* corridor) {
  GaParams p = base;
  p.locked = c.locked;
  *corridor = c.corridor;
  if (!(corridor->half_width > 0.0f)) return p;
  const std::size_t n = map.cells.size();
  std::size_t inside = 0;
  for (const std::int32_t cell : map.cells) {
    const int r = cell / map.grid.cols;
    if (in_corridor(map.grid, *corridor, static_cast<float>(r), static_cast<float>(cell - r * map.grid.cols))) ++inside;
  }
  if (4 * inside < n) {  // the path leaves the grid: the whole grid rather than a sliver of it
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

std::unique_ptr<Backend> make_backend(Device device, std::string* note) {
  if (device == Device::kCpu) return make_cpu_backend();
#if defined(EGOGA_WITH_CUDA)
  std::string why;
  if (cuda_device_usable(&why)) {
    try {
      return make_cuda_backend();
    } catch (const BackendError& e) {
      if (device == Device::kCuda) throw;
      why = e.what();  // device=auto: fall back to the CPU below
    }
  }
#else
  const std::string why = "egoga was built without the CUDA backend (no CUDA toolkit at build time)";
#endif
  if (device == Device::kCuda) throw BackendError("device='cuda' requested but " + why);
  if (note) *note = why;
  return make_cpu_backend();
}

}  // namespace egoga
