// SPDX-License-Identifier: MIT
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

namespace p3d {

/// Log lines go to stderr, prefixed with the elapsed time since the program started, so that
/// stdout stays free for results. `quiet` suppresses info lines (warnings still print).
void set_log_quiet(bool quiet);
void log_info(const std::string& message);
void log_warning(const std::string& message);

/// Progress of a long loop. On a terminal (stderr is a TTY) it redraws one line with a bar,
/// count, rate and ETA; otherwise it prints a plain log line at most every `log_interval_s`
/// seconds and once at the end, so that logs of background runs stay readable.
class Progress {
 public:
  Progress(std::string label, int64_t total, double log_interval_s = 10.0);
  ~Progress();
  /// Marks `n` more items done.
  void advance(int64_t n = 1);
  /// Prints the final line (called by the destructor if not called before).
  void finish();

 private:
  void print(bool final_line);

  std::string label_;
  int64_t total_;
  int64_t done_ = 0;
  double log_interval_s_;
  bool tty_;
  bool finished_ = false;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_print_;
};

/// "1h02m", "3m05s", "12.3s"
std::string format_duration(double seconds);

}  // namespace p3d
