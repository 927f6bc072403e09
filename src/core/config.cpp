// SPDX-License-Identifier: MIT
#include "core/config.h"

#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.h"
#include "core/resources.h"

namespace p3d {

Config Config::load(const std::string& name_or_path) {
  std::string path = name_or_path;
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    const std::string candidate = resource_path("configs/" + name_or_path + ".json");
    P3D_CHECK_INPUT(std::filesystem::is_regular_file(candidate, ec), name_or_path,
                    ": config not found (neither a file nor a name in ", resource_dir(), "/configs/)");
    path = candidate;
  }
  std::ifstream in(path);
  P3D_CHECK_INPUT(in.good(), path, ": cannot open config");
  std::stringstream ss;
  ss << in.rdbuf();
  nlohmann::json json;
  try {
    json = nlohmann::json::parse(ss.str(), nullptr, /*allow_exceptions=*/true, /*ignore_comments=*/true);
  } catch (const nlohmann::json::parse_error& e) {
    throw InputError(str_cat(path, ": invalid JSON: ", e.what()));
  }
  if (json.is_object() && json.contains("extends")) {
    // A variant of another config: that config with this file's keys merged in (RFC 7386).
    P3D_CHECK_INPUT(json["extends"].is_string(), path, ": \"extends\" must name a config");
    const std::string base_name = json["extends"].get<std::string>();
    static thread_local int depth = 0;  // configs extending each other in a cycle
    P3D_CHECK_INPUT(depth < 8, path, ": \"extends\" chain deeper than 8 (a cycle?)");
    ++depth;
    nlohmann::json merged;
    try {
      merged = load(base_name).json();
    } catch (...) {
      --depth;
      throw;
    }
    --depth;
    json.erase("extends");
    merged.merge_patch(json);
    return from_json(std::move(merged), path);
  }
  return from_json(std::move(json), path);
}

Config Config::from_json(nlohmann::json json, std::string source) {
  P3D_CHECK_INPUT(json.is_object(), source, ": config must be a JSON object");
  Config c;
  c.json_ = std::move(json);
  c.source_ = std::move(source);
  return c;
}

const nlohmann::json& Config::at(const std::string& path) const {
  const nlohmann::json* node = &json_;
  size_t start = 0;
  while (start <= path.size()) {
    const size_t dot = path.find('.', start);
    const std::string key = path.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    P3D_CHECK_INPUT(node->is_object() && node->contains(key), source_, ": missing key '", path, "'");
    node = &(*node)[key];
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  return *node;
}

bool Config::has(const std::string& path) const {
  try {
    at(path);
    return true;
  } catch (const InputError&) {
    return false;
  }
}

double Config::get_double(const std::string& path) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_number(), source_, ": '", path, "' must be a number, got ", v.dump());
  return v.get<double>();
}

int64_t Config::get_int(const std::string& path) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_number_integer(), source_, ": '", path, "' must be an integer, got ", v.dump());
  return v.get<int64_t>();
}

bool Config::get_bool(const std::string& path) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_boolean(), source_, ": '", path, "' must be true or false, got ", v.dump());
  return v.get<bool>();
}

std::string Config::get_string(const std::string& path) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_string(), source_, ": '", path, "' must be a string, got ", v.dump());
  return v.get<std::string>();
}

std::vector<int64_t> Config::get_int_list(const std::string& path, size_t expected_size) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_array(), source_, ": '", path, "' must be a list, got ", v.dump());
  P3D_CHECK_INPUT(expected_size == 0 || v.size() == expected_size, source_, ": '", path, "' must have ",
                  expected_size, " entries, got ", v.size());
  std::vector<int64_t> out;
  for (const auto& e : v) {
    P3D_CHECK_INPUT(e.is_number_integer(), source_, ": '", path, "' must hold integers, got ", e.dump());
    out.push_back(e.get<int64_t>());
  }
  return out;
}

std::vector<double> Config::get_double_list(const std::string& path, size_t expected_size) const {
  const auto& v = at(path);
  P3D_CHECK_INPUT(v.is_array(), source_, ": '", path, "' must be a list, got ", v.dump());
  P3D_CHECK_INPUT(expected_size == 0 || v.size() == expected_size, source_, ": '", path, "' must have ",
                  expected_size, " entries, got ", v.size());
  std::vector<double> out;
  for (const auto& e : v) {
    P3D_CHECK_INPUT(e.is_number(), source_, ": '", path, "' must hold numbers, got ", e.dump());
    out.push_back(e.get<double>());
  }
  return out;
}

}  // namespace p3d
