// Helpers of the configuration tests (torch-free): the message of a ConfigError, and a
// substring expectation that prints the whole message.
#pragma once

#include <gtest/gtest.h>

#include <exception>
#include <string>

#include "io/config.h"

namespace defom::testing {

// The message of the ConfigError that fn throws ("" and a test failure if it throws none).
template <class F>
std::string config_error_of(F&& fn) {
  try {
    fn();
  } catch (const ConfigError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "threw a non-ConfigError: " << e.what();
    return "";
  }
  ADD_FAILURE() << "no ConfigError thrown";
  return "";
}

}  // namespace defom::testing

#define EXPECT_CONTAINS(haystack, needle)                          \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) \
      << "expected to find \"" << (needle) << "\" in:\n"           \
      << (haystack)
