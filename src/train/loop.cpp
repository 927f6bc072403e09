// SPDX-License-Identifier: MIT
#include "train/loop.h"

#include <atomic>
#include <cmath>
#include <csignal>
#include <fstream>
#include <sstream>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::train {

double step_lr(double base, const std::vector<int64_t>& steps, double gamma, int64_t iteration) {
  double lr = base;
  for (int64_t s : steps)
    if (iteration >= s) lr *= gamma;
  return lr;
}

void TrainSchedule::read(const Config& c, const std::string& section) {
  const std::string p = section + ".";
  batch_size = c.get_int(p + "batch_size");
  learning_rate = c.get_double(p + "learning_rate");
  iterations = c.get_int(p + "iterations");
  lr_steps = c.get_int_list(p + "lr_steps");
  lr_gamma = c.get_double(p + "lr_gamma");
  checkpoint_every = c.get_int(p + "checkpoint_every");
  log_every = c.get_int(p + "log_every");
  validate_every = c.get_int(p + "validate_every");
  validation_images = c.get_int(p + "validation_images");
  train_list = c.get_string(p + "train_list");
  val_list = c.get_string(p + "val_list");
  seed = static_cast<uint64_t>(c.get_int(p + "seed"));
  float64 = c.has(p + "float64") && c.get_bool(p + "float64");
  weight_decay = c.has(p + "weight_decay") ? c.get_double(p + "weight_decay") : 0.0;
  P3D_CHECK_INPUT(weight_decay >= 0 && std::isfinite(weight_decay), c.source(), ": ", section,
                  ".weight_decay must be >= 0, got ", weight_decay);
  P3D_CHECK_INPUT(batch_size > 0 && iterations > 0 && checkpoint_every > 0 && log_every > 0 && validate_every > 0 &&
                      learning_rate > 0,
                  c.source(), ": ", section,
                  ": batch_size, iterations, checkpoint_every, log_every, validate_every and learning_rate must be "
                  "positive");
}

LoopOptions loop_options(const std::string& name, const TrainSchedule& schedule, const std::string& out_dir,
                         int64_t start, int64_t total, std::vector<std::string> loss_keys) {
  LoopOptions o;
  o.name = name;
  o.start = start;
  o.total = total;
  o.log_every = schedule.log_every;
  o.checkpoint_every = schedule.checkpoint_every;
  o.validate_every = schedule.validate_every;
  o.csv_path = out_dir + "/losses.csv";
  o.validation_path = out_dir + "/validation.jsonl";
  o.loss_keys = std::move(loss_keys);
  o.report_dir = out_dir;
  return o;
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
