// SPDX-License-Identifier: MIT
// Helpers shared by the test suites.
#pragma once

#include <gtest/gtest.h>

#include <random>
#include <string>
#include <utility>
#include <vector>

#include "core/error.h"
#include "io/ndarray.h"

namespace p3d::test {

/// The InputError message of f(); adds a test failure and returns "" when f() throws none.
template <class F>
std::string input_error_of(F&& f) {
  try {
    std::forward<F>(f)();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected InputError";
  return "";
}

/// An array of the given type with random bytes (bool as 0/1), float bit patterns included.
inline io::NdArray random_array(io::DType dtype, std::vector<int64_t> shape, std::mt19937& rng) {
  io::NdArray a(dtype, std::move(shape));
  for (uint8_t& b : a.data) b = static_cast<uint8_t>(rng());
  if (dtype == io::DType::kBool)
    for (uint8_t& b : a.data) b &= 1;
  return a;
}

}  // namespace p3d::test
