// numpy legacy RandomState reproduction: the golden vectors of numbers.json.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numeric>
#include <random>
#include <set>

#include "data/numpy_random.h"
#include "golden_dir.h"

namespace defom::data {
namespace {

nlohmann::json golden_numbers() {
  std::ifstream in(defom::testing::golden_path("numbers.json"));
  return nlohmann::json::parse(in);
}

TEST(NumpyRandom, Mt19937FirstOutputsOfInitGenrand) {
  // The reference MT19937 (init_genrand(5489)) first outputs, as numpy's seed(5489) gives them.
  NumpyRandomState rs(5489);
  EXPECT_EQ(rs.next_uint32(), 3499211612u);
  EXPECT_EQ(rs.next_uint32(), 581869302u);
  EXPECT_EQ(rs.next_uint32(), 3890346734u);
}

TEST(NumpyRandom, SeedingEqualsStdMt19937) {
  // numpy's mt19937_seed is init_genrand, the seeding of std::mt19937.
  for (std::uint32_t seed : {0u, 1u, 1000u, 4294967295u}) {
    NumpyRandomState rs(seed);
    std::mt19937 ref(seed);
    for (int i = 0; i < 2000; ++i)
      ASSERT_EQ(rs.next_uint32(), ref()) << "seed " << seed << " i " << i;
  }
}

TEST(NumpyRandom, PermutationOf10MatchesNumpy) {
  DEFOM_REQUIRE_GOLDEN();
  const auto t = golden_numbers().at("things_test_val_subset");
  const auto expected = t.at("permutation_of_10").get<std::vector<std::int64_t>>();
  NumpyRandomState rs(1000);
  EXPECT_EQ(rs.permutation(10), expected);
}

TEST(NumpyRandom, ThingsFirst400MatchNumpy) {
  DEFOM_REQUIRE_GOLDEN();
  const auto t = golden_numbers().at("things_test_val_subset");
  const auto n = t.at("N").get<std::int64_t>();
  const auto first = t.at("first_400").get<std::vector<std::int64_t>>();
  ASSERT_EQ(n, 4370);
  ASSERT_EQ(first.size(), 400u);
  NumpyRandomState rs(1000);
  const std::vector<std::int64_t> perm = rs.permutation(n);
  ASSERT_EQ(perm.size(), static_cast<std::size_t>(n));
  EXPECT_EQ(std::vector<std::int64_t>(perm.begin(), perm.begin() + 400), first);

  // things_validation_indices: the same set, in increasing order.
  std::vector<std::size_t> sorted(first.begin(), first.end());
  std::sort(sorted.begin(), sorted.end());
  EXPECT_EQ(things_validation_indices(static_cast<std::size_t>(n)), sorted);
}

TEST(NumpyRandom, PermutationIsAPermutation) {
  NumpyRandomState rs(7);
  std::vector<std::int64_t> p = rs.permutation(1000);
  std::sort(p.begin(), p.end());
  std::vector<std::int64_t> iota(1000);
  std::iota(iota.begin(), iota.end(), 0);
  EXPECT_EQ(p, iota);
  EXPECT_TRUE(NumpyRandomState(1).permutation(0).empty());
  EXPECT_EQ(NumpyRandomState(1).permutation(1), std::vector<std::int64_t>{0});
  EXPECT_THROW(NumpyRandomState(1).permutation(-1), std::invalid_argument);
}

TEST(NumpyRandom, RandomIntervalStaysInRange) {
  NumpyRandomState rs(123);
  EXPECT_EQ(rs.random_interval(0), 0u);
  for (std::uint64_t max :
       {1ull, 2ull, 5ull, 1000ull, 0xffffffffull, 0x100000000ull, 0x123456789abull}) {
    for (int i = 0; i < 200; ++i) EXPECT_LE(rs.random_interval(max), max);
  }
}

TEST(NumpyRandom, ValidationIndicesOfSmallListingsKeepEverything) {
  // Fewer than 400 images: permutation(n)[:400] is all of them.
  const auto idx = things_validation_indices(12);
  std::vector<std::size_t> all(12);
  std::iota(all.begin(), all.end(), 0);
  EXPECT_EQ(idx, all);
  const auto some = things_validation_indices(450);
  EXPECT_EQ(some.size(), 400u);
  EXPECT_TRUE(std::is_sorted(some.begin(), some.end()));
  EXPECT_EQ(std::set<std::size_t>(some.begin(), some.end()).size(), 400u);
}

}  // namespace
}  // namespace defom::data
