// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <functional>
#include <ostream>
#include <string>
#include <vector>

namespace p3d {

/// Writes a file so that readers never see a partial result and an existing file is never lost
/// on failure: the content goes to `<path>.tmp.<pid>` in the same directory, which is renamed over
/// `path` only after `write` returned and the stream was flushed without error. On any exception
/// the temporary file is removed and the exception propagates. Parent directories must exist.
void write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write);

/// Convenience overload: writes `bytes` atomically.
void write_file_atomic(const std::string& path, const std::vector<uint8_t>& bytes);
void write_file_atomic(const std::string& path, const std::string& text);

/// Reads a whole file; throws InputError naming the path when it is missing or unreadable.
std::vector<uint8_t> read_file_bytes(const std::string& path);

/// Creates `dir` and its parents (no error when it exists); throws InputError on failure.
void make_directories(const std::string& dir);

}  // namespace p3d
