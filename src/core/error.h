// SPDX-License-Identifier: MIT
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>

namespace p3d {

/// Bad input from the user: a missing or corrupt file, a wrong shape, a bad option value.
/// The CLI prints the message as one line and exits with code 2.
class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& what) : std::runtime_error(what) {}
};

/// Wrong command-line usage (unknown option, missing argument). Exit code 2.
class UsageError : public std::runtime_error {
 public:
  explicit UsageError(const std::string& what) : std::runtime_error(what) {}
};

namespace detail {
inline void append_all(std::ostringstream&) {}
template <class T, class... Rest>
void append_all(std::ostringstream& os, const T& v, const Rest&... rest) {
  os << v;
  append_all(os, rest...);
}
}  // namespace detail

/// Concatenates all arguments with operator<< into one string.
template <class... Args>
std::string str_cat(const Args&... args) {
  std::ostringstream os;
  detail::append_all(os, args...);
  return os.str();
}

/// Throws InputError(str_cat(args...)) when `cond` is false. Use at every boundary where
/// user-supplied data enters (file readers, CLI options); the message must name the file,
/// field or value at fault.
#define P3D_CHECK_INPUT(cond, ...)                            \
  do {                                                        \
    if (!(cond)) throw ::p3d::InputError(::p3d::str_cat(__VA_ARGS__)); \
  } while (0)

}  // namespace p3d
