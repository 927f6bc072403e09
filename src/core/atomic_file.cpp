// SPDX-License-Identifier: MIT
#include "core/atomic_file.h"

#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"

namespace p3d {

void write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write) {
  const std::string tmp = str_cat(path, ".tmp.", ::getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    P3D_CHECK_INPUT(out.good(), path, ": cannot open for writing: ", std::strerror(errno));
    try {
      write(out);
      out.flush();
      P3D_CHECK_INPUT(out.good(), path, ": write failed: ", std::strerror(errno));
    } catch (...) {
      out.close();
      std::remove(tmp.c_str());
      throw;
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string reason = std::strerror(errno);
    std::remove(tmp.c_str());
    throw InputError(str_cat(path, ": cannot rename temporary file into place: ", reason));
  }
}

void write_file_atomic(const std::string& path, const std::vector<uint8_t>& bytes) {
  write_file_atomic(path, [&](std::ostream& out) {
    out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  });
}

void write_file_atomic(const std::string& path, const std::string& text) {
  write_file_atomic(path, [&](std::ostream& out) { out << text; });
}

std::vector<uint8_t> read_file_bytes(const std::string& path) {
  std::error_code ec;
  P3D_CHECK_INPUT(std::filesystem::exists(path, ec), path, ": file not found");
  P3D_CHECK_INPUT(!std::filesystem::is_directory(path, ec), path, ": is a directory, expected a file");
  std::ifstream in(path, std::ios::binary);
  P3D_CHECK_INPUT(in.good(), path, ": cannot open: ", std::strerror(errno));
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  P3D_CHECK_INPUT(size >= 0, path, ": cannot determine size");
  in.seekg(0, std::ios::beg);
  std::vector<uint8_t> bytes(static_cast<size_t>(size));
  if (size > 0) in.read(reinterpret_cast<char*>(bytes.data()), size);
  P3D_CHECK_INPUT(in.good() || in.eof(), path, ": read failed");
  return bytes;
}

void make_directories(const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  P3D_CHECK_INPUT(!ec, dir, ": cannot create directory: ", ec.message());
}

}  // namespace p3d
