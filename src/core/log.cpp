// SPDX-License-Identifier: MIT
#include "core/log.h"

#include <unistd.h>

#include <cstdio>
#include <mutex>

#include "core/error.h"

namespace p3d {
namespace {
bool g_quiet = false;
std::mutex g_log_mutex;
const auto g_program_start = std::chrono::steady_clock::now();

double seconds_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

void emit(const char* level, const std::string& message) {
  std::lock_guard<std::mutex> lock(g_log_mutex);
  std::fprintf(stderr, "[%8.1fs] %s%s\n", seconds_since(g_program_start), level, message.c_str());
  std::fflush(stderr);
}
}  // namespace

void set_log_quiet(bool quiet) { g_quiet = quiet; }

void log_info(const std::string& message) {
  if (!g_quiet) emit("", message);
}

void log_warning(const std::string& message) { emit("warning: ", message); }

std::string format_duration(double seconds) {
  char buf[32];
  if (seconds < 0 || seconds != seconds) return "?";
  if (seconds < 60) {
    std::snprintf(buf, sizeof(buf), "%.1fs", seconds);
  } else if (seconds < 3600) {
    std::snprintf(buf, sizeof(buf), "%dm%02ds", static_cast<int>(seconds) / 60, static_cast<int>(seconds) % 60);
  } else {
    std::snprintf(buf, sizeof(buf), "%dh%02dm", static_cast<int>(seconds) / 3600,
                  (static_cast<int>(seconds) % 3600) / 60);
  }
  return buf;
}

Progress::Progress(std::string label, int64_t total, double log_interval_s)
    : label_(std::move(label)),
      total_(total),
      log_interval_s_(log_interval_s),
      tty_(::isatty(STDERR_FILENO) == 1),
      start_(std::chrono::steady_clock::now()),
      last_print_(start_) {}

Progress::~Progress() {
  try {
    finish();
  } catch (...) {
  }
}

void Progress::advance(int64_t n) {
  done_ += n;
  const double since_print = seconds_since(last_print_);
  if ((tty_ && since_print >= 0.1) || (!tty_ && since_print >= log_interval_s_)) print(false);
}

void Progress::finish() {
  if (finished_) return;
  finished_ = true;
  if (!g_quiet) print(true);
}

void Progress::print(bool final_line) {
  if (g_quiet) return;
  last_print_ = std::chrono::steady_clock::now();
  const double elapsed = seconds_since(start_);
  const double rate = elapsed > 0 ? done_ / elapsed : 0.0;
  const double eta = (rate > 0 && total_ > done_) ? (total_ - done_) / rate : 0.0;
  const double fraction = total_ > 0 ? static_cast<double>(done_) / total_ : 1.0;
  std::string line;
  if (tty_) {
    constexpr int kWidth = 28;
    const int filled = static_cast<int>(fraction * kWidth);
    line = "\r" + label_ + " [" + std::string(filled, '#') + std::string(kWidth - filled, '.') + "] ";
  } else {
    line = label_ + ": ";
  }
  char buf[160];
  std::snprintf(buf, sizeof(buf), "%lld/%lld (%.0f%%) %.2f/s, elapsed %s, eta %s",
                static_cast<long long>(done_), static_cast<long long>(total_), 100.0 * fraction, rate,
                format_duration(elapsed).c_str(), final_line ? "0s" : format_duration(eta).c_str());
  line += buf;
  std::lock_guard<std::mutex> lock(g_log_mutex);
  if (tty_) {
    std::fprintf(stderr, "%s\033[K%s", line.c_str(), final_line ? "\n" : "");
  } else {
    std::fprintf(stderr, "[%8.1fs] %s\n", seconds_since(g_program_start), line.c_str());
  }
  std::fflush(stderr);
}

}  // namespace p3d
