// SPDX-License-Identifier: MIT
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace p3d {

/// A configuration file (JSON with // and /* */ comments allowed), e.g. configs/paper.json.
/// Accessors take dotted paths ("grid.voxel_size") and throw InputError naming the file and the
/// key when a value is missing or has the wrong type, so a bad config fails on load, not later.
class Config {
 public:
  /// Loads `name_or_path`: an existing file path, or a bare name ("paper", "cpu") looked up as
  /// configs/<name>.json in the source tree. A file with "extends": "<name or path>" is that
  /// config with the file's other keys merged in (JSON merge patch: objects merge, values replace).
  static Config load(const std::string& name_or_path);
  static Config from_json(nlohmann::json json, std::string source);

  const std::string& source() const { return source_; }
  const nlohmann::json& json() const { return json_; }
  bool has(const std::string& path) const;

  double get_double(const std::string& path) const;
  int64_t get_int(const std::string& path) const;
  bool get_bool(const std::string& path) const;
  std::string get_string(const std::string& path) const;
  std::vector<int64_t> get_int_list(const std::string& path, size_t expected_size = 0) const;
  std::vector<double> get_double_list(const std::string& path, size_t expected_size = 0) const;

 private:
  const nlohmann::json& at(const std::string& path) const;

  nlohmann::json json_;
  std::string source_;
};

}  // namespace p3d
