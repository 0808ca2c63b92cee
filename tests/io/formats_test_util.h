// Helpers of the image and ground-truth format tests (test_formats*.cpp): raw file writes, the
// atomic writers' leftovers, bit-exact map comparison, and the expected FormatError.
#pragma once

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <string>

#include "io/formats.h"

namespace defom::testing {

inline void write_raw(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ASSERT_TRUE(out.good()) << path;
}

inline bool has_temp_files(const std::filesystem::path& dir) {
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir)) {
    if (e.path().filename().string().find(".tmp.") != std::string::npos) return true;
  }
  return false;
}

// Runs `f`, expecting a FormatError; returns its message ("" and a test failure otherwise).
template <typename F>
std::string format_error_of(F&& f) {
  try {
    f();
  } catch (const io::FormatError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected FormatError, got another exception: " << e.what();
    return "";
  }
  ADD_FAILURE() << "expected FormatError, nothing was thrown";
  return "";
}

// Same size, type and bit pattern.
inline ::testing::AssertionResult bits_equal(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) {
    return ::testing::AssertionFailure()
           << "size/type differ: " << a.cols << "x" << a.rows << " t" << a.type() << " vs "
           << b.cols << "x" << b.rows << " t" << b.type();
  }
  const std::size_t row_bytes = a.cols * a.elemSize();
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), row_bytes) != 0) {
      return ::testing::AssertionFailure() << "row " << y << " differs";
    }
  }
  return ::testing::AssertionSuccess();
}

}  // namespace defom::testing

#define EXPECT_FORMAT_ERROR(stmt, substr)                                                      \
  do {                                                                                         \
    const std::string msg_ = ::defom::testing::format_error_of([&] { (void)(stmt); });         \
    EXPECT_NE(msg_.find(substr), std::string::npos) << "message: '" << msg_ << "'"             \
                                                    << " should contain '" << (substr) << "'"; \
  } while (0)
