// SPDX-License-Identifier: MIT
// Helpers shared by the test suites.
#pragma once

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <array>
#include <cstdio>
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

/// Exit code and combined stdout + stderr of one run of the panoptic3d executable.
struct RunResult {
  int exit_code = -1;
  std::string output;
};

/// Runs `panoptic3d <args>` (the binary CMake built, P3D_CLI_PATH) through the shell.
inline RunResult run_cli(const std::string& args) {
  const std::string cmd = std::string(P3D_CLI_PATH) + " " + args + " 2>&1";
  RunResult r;
  FILE* pipe = ::popen(cmd.c_str(), "r");
  if (!pipe) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), pipe)) > 0) r.output.append(buf.data(), n);
  const int status = ::pclose(pipe);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

}  // namespace p3d::test
