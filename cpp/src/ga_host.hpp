#pragma once
// Host-side helpers of the GA shared by the backends (not part of the public headers).

#include <cstdint>
#include <vector>

#include "egoga/types.hpp"

namespace egoga {

/// Eq. 11 selection: sort the population by (cost, position), keeping the three arrays aligned.
void sort_population(std::vector<Motion>* pop, std::vector<double>* cost, std::vector<std::uint32_t>* count);

}  // namespace egoga
