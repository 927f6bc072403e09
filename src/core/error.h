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

/// The first line of `message`, fit to print on a terminal: control characters and bytes that are
/// not part of valid UTF-8 (a binary file's bytes quoted by a parser) become "\xNN"; UTF-8 text
/// (non-ASCII file names) stays as it is.
inline std::string printable_line(const std::string& message) {
  const std::string s = message.substr(0, message.find('\n'));
  static const char* hex = "0123456789abcdef";
  std::string out;
  for (size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    size_t n = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xe ? 3 : (c >> 3) == 0x1e ? 4 : 0;
    bool ok = n > 0 && i + n <= s.size() && !(n == 1 && (c < 0x20 || c == 0x7f)) && !(n == 2 && c < 0xc2);
    for (size_t k = 1; ok && k < n; ++k) ok = (static_cast<unsigned char>(s[i + k]) >> 6) == 0x2;
    if (ok) {
      out.append(s, i, n);
      i += n;
    } else {
      out += "\\x";
      out += hex[c >> 4];
      out += hex[c & 0xf];
      ++i;
    }
  }
  return out;
}

/// Throws InputError(str_cat(args...)) when `cond` is false. Use at every boundary where
/// user-supplied data enters (file readers, CLI options); the message must name the file,
/// field or value at fault.
#define P3D_CHECK_INPUT(cond, ...)                            \
  do {                                                        \
    if (!(cond)) throw ::p3d::InputError(::p3d::str_cat(__VA_ARGS__)); \
  } while (0)

}  // namespace p3d
