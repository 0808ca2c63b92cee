// splitmix64 (Steele, Lea and Flood; the constants of Vigna's reference implementation): the
// one mixing function behind defom's seeded streams: the deterministic weight fill
// (models/fill.cpp, as ../shared/golden/FILL.md specifies it), the synthetic scenes
// (data/synth.cpp) and the augmentation seeds (data/augment.cpp).
#pragma once

#include <cstdint>

namespace defom::util {

constexpr std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

}  // namespace defom::util
