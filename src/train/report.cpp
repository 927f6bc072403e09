// SPDX-License-Identifier: MIT
#include "train/report.h"

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/html.h"
#include "core/log.h"

namespace p3d::train {

// Defined in the build-generated report_assets.cpp (see CMakeLists.txt).
extern const char* const kReportTemplate;
extern const char* const kReportApp;
extern const char* const kUplotSource;
extern const char* const kUplotStyle;
extern const bool kReportAssetsEmbedded;

namespace fs = std::filesystem;

bool report_available() { return kReportAssetsEmbedded; }

namespace {

std::vector<std::string> split_fields(const std::string& line) {
  std::vector<std::string> f;
  std::stringstream ss(line);
  std::string x;
  while (std::getline(ss, x, ',')) f.push_back(x);
  if (!line.empty() && line.back() == ',') f.emplace_back();
  return f;
}

// A CSV field as a number: false when the whole field is not one (NaN and inf parse; the caller
// stores them as JSON null).
bool parse_number(const std::string& s, double* v) {
  if (s.empty()) return false;
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size();
}

void read_losses(const std::string& path, const std::string& shown, nlohmann::json& run) {
  std::ifstream in(path);
  std::string line;
  if (!std::getline(in, line) || line.empty()) {
    run["errors"].push_back(shown + ": empty (no header)");
    return;
  }
  const std::vector<std::string> columns = split_fields(line);
  run["columns"] = columns;
  for (int64_t n = 2; std::getline(in, line); ++n) {
    if (line.empty()) continue;
    const std::vector<std::string> f = split_fields(line);
    if (f.size() != columns.size()) {
      run["errors"].push_back(str_cat(shown, " line ", n, ": ", f.size(), " fields, the header has ", columns.size()));
      continue;
    }
    nlohmann::json row = nlohmann::json::array();
    bool ok = true;
    for (size_t j = 0; j < f.size() && ok; ++j) {
      double v = 0;
      if (!parse_number(f[j], &v)) {
        run["errors"].push_back(str_cat(shown, " line ", n, ": '", f[j], "' in column ", columns[j], " is not a number"));
        ok = false;
      } else {
        row.push_back(std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr));
      }
    }
    if (ok) run["rows"].push_back(std::move(row));
  }
}

// Nested numeric fields flattened to dotted keys ("per_level.occupancy"); other values dropped.
void flatten_numbers(const nlohmann::json& j, const std::string& prefix, nlohmann::json& out) {
  for (const auto& [k, v] : j.items()) {
    const std::string key = prefix.empty() ? k : prefix + "." + k;
    if (v.is_number()) out[key] = v;
    else if (v.is_object()) flatten_numbers(v, key, out);
  }
}

void read_validation(const std::string& path, const std::string& shown, nlohmann::json& run) {
  std::ifstream in(path);
  std::string line;
  for (int64_t n = 1; std::getline(in, line); ++n) {
    if (line.empty()) continue;
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(line);
    } catch (const nlohmann::json::exception& e) {
      run["errors"].push_back(str_cat(shown, " line ", n, ": not JSON (", e.what(), ")"));
      continue;
    }
    if (!j.is_object() || !j.contains("iteration") || !j["iteration"].is_number()) {
      run["errors"].push_back(str_cat(shown, " line ", n, ": no numeric \"iteration\""));
      continue;
    }
    nlohmann::json flat = nlohmann::json::object();
    flatten_numbers(j, "", flat);
    run["validation"].push_back(std::move(flat));
  }
}

}  // namespace

nlohmann::json read_run_logs(const std::string& dir) {
  P3D_CHECK_INPUT(fs::is_directory(dir), dir, ": no such run folder");
  const std::string csv = (fs::path(dir) / "losses.csv").string(), jsonl = (fs::path(dir) / "validation.jsonl").string();
  P3D_CHECK_INPUT(fs::exists(csv) || fs::exists(jsonl), dir,
                  ": no losses.csv or validation.jsonl (not a training run folder)");
  std::string name = fs::path(dir).lexically_normal().filename().string();
  if (name.empty()) name = fs::path(dir).lexically_normal().parent_path().filename().string();
  nlohmann::json run{{"name", name},
                     {"path", dir},
                     {"columns", nlohmann::json::array()},
                     {"rows", nlohmann::json::array()},
                     {"validation", nlohmann::json::array()},
                     {"config", nullptr},
                     {"command", nullptr},
                     {"errors", nlohmann::json::array()}};
  if (fs::exists(csv)) read_losses(csv, name + "/losses.csv", run);
  if (fs::exists(jsonl)) read_validation(jsonl, name + "/validation.jsonl", run);
  const std::string config = (fs::path(dir) / "config.json").string();
  if (fs::exists(config)) {
    std::ifstream in(config);
    try {
      run["config"] = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      run["errors"].push_back(str_cat(name, "/config.json: not JSON (", e.what(), ")"));
    }
  }
  const std::string command = (fs::path(dir) / "command.txt").string();
  if (fs::exists(command)) {
    const std::vector<uint8_t> b = read_file_bytes(command);
    run["command"] = std::string(b.begin(), b.end());
  }
  return run;
}

std::string build_report_html(const std::vector<std::string>& run_dirs) {
  P3D_CHECK_INPUT(report_available(),
                  "report: this build has no embedded uPlot (run scripts/setup.sh, which runs npm ci in viewer/, then rebuild)");
  P3D_CHECK_INPUT(!run_dirs.empty(), "report: no run folder given");
  nlohmann::json data{{"runs", nlohmann::json::array()}};
  std::string title;
  for (const std::string& d : run_dirs) {
    nlohmann::json run = read_run_logs(d);
    for (const auto& other : data["runs"])
      if (other["name"] == run["name"]) run["name"] = d;  // two folders of one name: their paths label them
    title += (title.empty() ? "" : " vs ") + run["name"].get<std::string>();
    data["runs"].push_back(std::move(run));
  }
  data["title"] = title;
  std::string html = kReportTemplate;
  replace_once(html, "{{TITLE}}", html_escape(title));
  replace_once(html, "{{UPLOT_CSS}}", script_safe(kUplotStyle));
  replace_once(html, "{{DATA}}", script_safe(data.dump()));
  replace_once(html, "{{UPLOT}}", script_safe(kUplotSource));
  replace_once(html, "{{APP}}", script_safe(kReportApp));
  return html;
}

void write_report(const std::vector<std::string>& run_dirs, const std::string& out) {
  write_file_atomic(out, build_report_html(run_dirs));
}

void append_run_command(const std::string& dir, const std::string& command) {
  make_directories(dir);
  std::ofstream(fs::path(dir) / "command.txt", std::ios::app) << command << "\n";
}

namespace {
std::mutex pending_mutex;
std::string pending_command;  // guarded by pending_mutex
}  // namespace

void set_run_command(const std::string& command) {
  std::lock_guard<std::mutex> lock(pending_mutex);
  pending_command = command;
}

void append_pending_run_command(const std::string& dir) {
  std::string command;
  {
    std::lock_guard<std::mutex> lock(pending_mutex);
    command.swap(pending_command);
  }
  if (!command.empty()) append_run_command(dir, command);
}

void refresh_run_report(const std::string& dir) {
  if (!report_available()) return;
  try {
    write_report({dir}, (fs::path(dir) / "report.html").string());
  } catch (const std::exception& e) {
    log_warning(str_cat("report: ", dir, "/report.html not rewritten: ", e.what()));
  }
}

}  // namespace p3d::train
