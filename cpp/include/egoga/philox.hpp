#pragma once
/// Philox-4x32-10 counter-based random numbers (Salmon et al., SC'11), shared by host and device.
///
/// A draw is a pure function of (key, counter): the GA keys it by the user's seed and counts by
/// (frame, generation, individual, purpose), so the CPU loop and the CUDA kernels draw the same
/// numbers for the same individual without any generator state.

#include <cstdint>

#include "egoga/hd.hpp"

namespace egoga {

/// Four 32-bit words of Philox output.
struct Philox4 {
  std::uint32_t v[4];
};

/// What a draw is used for: the fourth counter word, so draws for different purposes never collide.
enum RngPurpose : std::uint32_t {
  kRngSeed = 1u,        ///< eq. 7: perturbation of a seeded candidate
  kRngChoice = 2u,      ///< operator and parent choice of a child
  kRngMutation = 3u,    ///< eq. 12: mutation offsets
  kRngPlane = 4u,       ///< perturbations of the ground-plane genes (seed and mutation)
};

EGOGA_HD std::uint32_t mulhilo32(std::uint32_t a, std::uint32_t b, std::uint32_t* hi) {
  const std::uint64_t p = static_cast<std::uint64_t>(a) * static_cast<std::uint64_t>(b);
  *hi = static_cast<std::uint32_t>(p >> 32);
  return static_cast<std::uint32_t>(p);
}

/// Philox-4x32 with 10 rounds: the standard constants of Random123 / cuRAND.
EGOGA_HD Philox4 philox4x32_10(std::uint32_t c0, std::uint32_t c1, std::uint32_t c2, std::uint32_t c3,
                               std::uint32_t k0, std::uint32_t k1) {
  const std::uint32_t kM0 = 0xD2511F53u, kM1 = 0xCD9E8D57u;
  const std::uint32_t kW0 = 0x9E3779B9u, kW1 = 0xBB67AE85u;
  for (int round = 0; round < 10; ++round) {
    std::uint32_t hi0, hi1;
    const std::uint32_t lo0 = mulhilo32(kM0, c0, &hi0);
    const std::uint32_t lo1 = mulhilo32(kM1, c2, &hi1);
    const std::uint32_t n0 = hi1 ^ c1 ^ k0;
    const std::uint32_t n2 = hi0 ^ c3 ^ k1;
    c0 = n0;
    c1 = lo1;
    c2 = n2;
    c3 = lo0;
    k0 += kW0;
    k1 += kW1;
  }
  Philox4 out;
  out.v[0] = c0;
  out.v[1] = c1;
  out.v[2] = c2;
  out.v[3] = c3;
  return out;
}

/// Draw keyed by the 64-bit user seed and counted by (frame, generation, individual, purpose).
EGOGA_HD Philox4 draw(std::uint64_t seed, std::uint32_t frame, std::uint32_t generation,
                      std::uint32_t individual, std::uint32_t purpose) {
  return philox4x32_10(frame, generation, individual, purpose, static_cast<std::uint32_t>(seed),
                       static_cast<std::uint32_t>(seed >> 32));
}

/// Uniform float in [0, 1) from the top 24 bits of a word (exact in float, identical everywhere).
EGOGA_HD float to_unit(std::uint32_t u) {
  return static_cast<float>(u >> 8) * (1.0f / 16777216.0f);
}

/// Uniform float in [-1, 1) from a word.
EGOGA_HD float to_symmetric(std::uint32_t u) {
  return 2.0f * to_unit(u) - 1.0f;
}

}  // namespace egoga
