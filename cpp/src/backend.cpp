// Backend selection: CPU always, CUDA when compiled in and a device is usable.

#include <string>

#include "egoga/backend.hpp"
#include "egoga/errors.hpp"

namespace egoga {

#if defined(EGOGA_WITH_CUDA)
// Defined in cpp/cuda/cuda_backend.cu.
std::unique_ptr<Backend> make_cuda_backend();
bool cuda_device_usable(std::string* why);
#endif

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
