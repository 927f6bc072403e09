// SPDX-License-Identifier: MIT
#include "train/loop.h"

#include <atomic>
#include <csignal>
#include <fstream>
#include <sstream>

#include "core/atomic_file.h"

namespace p3d::train {

double step_lr(double base, const std::vector<int64_t>& steps, double gamma, int64_t iteration) {
  double lr = base;
  for (int64_t s : steps)
    if (iteration >= s) lr *= gamma;
  return lr;
}

void truncate_csv(const std::string& path, int64_t iteration) {
  std::ifstream in(path);
  if (!in) return;
  std::ostringstream kept;
  std::string line;
  bool header = true;
  while (std::getline(in, line)) {
    if (header || std::stoll(line.substr(0, line.find(','))) <= iteration) kept << line << "\n";
    header = false;
  }
  in.close();
  write_file_atomic(path, kept.str());
}

void write_csv_header(const std::string& path, const std::vector<std::string>& keys) {
  write_file_atomic(path, [&](std::ostream& o) {
    o << "iteration,lr";
    for (const auto& k : keys) o << "," << k;
    o << ",seconds_per_iteration\n";
  });
}

namespace {
// The handler resets itself, so a second signal takes the default action.
std::atomic<int> g_stop_signal{0};
extern "C" void request_stop(int sig) {
  g_stop_signal.store(sig);
  std::signal(sig, SIG_DFL);
}
}  // namespace

StopOnSignal::StopOnSignal() {
  g_stop_signal.store(0);
  old_int_ = std::signal(SIGINT, request_stop);
  old_term_ = std::signal(SIGTERM, request_stop);
}

StopOnSignal::~StopOnSignal() {
  std::signal(SIGINT, old_int_);
  std::signal(SIGTERM, old_term_);
}

int StopOnSignal::stop_signal() { return g_stop_signal.load(); }

namespace detail {
std::string format_number(double v) {
  std::ostringstream s;
  s.precision(6);
  s << v;
  return s.str();
}
}  // namespace detail

}  // namespace p3d::train
