// SPDX-License-Identifier: MIT
// The template body of run_training_loop (train/loop.h).
#pragma once

#include <fstream>
#include <sstream>

#include "core/log.h"
#include "train/report.h"

namespace p3d::train {

namespace detail {
std::string format_number(double v);
}  // namespace detail

template <class Batch>
LoopResult run_training_loop(const LoopOptions& o, const std::function<Batch(int64_t)>& prepare,
                             const std::function<std::map<std::string, double>(Batch&, int64_t)>& step,
                             const std::function<void(int64_t)>& checkpoint,
                             const std::function<std::optional<nlohmann::json>(int64_t)>& validate) {
  const std::string report_dir = o.writes ? o.report_dir : std::string();
  if (!report_dir.empty()) append_pending_run_command(report_dir);  // every check has passed
  LoopResult result;
  result.iterations_done = o.start;
  std::map<std::string, double> sums;
  int64_t in_interval = 0;
  double lr = 0;
  auto interval_start = std::chrono::steady_clock::now();
  Progress bar(o.name, o.total - o.start);
  std::future<Batch> next;
  if (o.start < o.total) next = std::async(std::launch::async, prepare, o.start);
  const StopOnSignal stop_on_signal;
  for (int64_t it = o.start; it < o.total; ++it) {
    Batch batch = next.get();
    if (it + 1 < o.total) next = std::async(std::launch::async, prepare, it + 1);
    const std::map<std::string, double> losses = step(batch, it);
    for (const auto& k : o.loss_keys) sums[k] += losses.count(k) ? losses.at(k) : 0.0;
    if (losses.count("lr")) lr = losses.at("lr");
    ++in_interval;
    const int64_t done = it + 1;
    result.iterations_done = done;
    bar.advance();
    if (o.writes && (done % o.log_every == 0 || done == o.total)) {
      const double secs =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - interval_start).count() / in_interval;
      std::ostringstream row;
      row << done << "," << detail::format_number(lr);
      for (const auto& k : o.loss_keys) row << "," << detail::format_number(sums[k] / in_interval);
      row << "," << detail::format_number(secs) << "\n";
      std::ofstream(o.csv_path, std::ios::app) << row.str();
      result.logged_totals.push_back(sums["total"] / in_interval);
      sums.clear();
      in_interval = 0;
      interval_start = std::chrono::steady_clock::now();
    }
    const bool checkpointed = o.writes && (done % o.checkpoint_every == 0 || done == o.total);
    if (checkpointed) checkpoint(done);
    if (o.writes && (done % o.validate_every == 0 || done == o.total)) {
      if (std::optional<nlohmann::json> m = validate(done)) {
        (*m)["iteration"] = done;
        std::ofstream(o.validation_path, std::ios::app) << m->dump() << "\n";
      }
    }
    if (checkpointed && !report_dir.empty()) refresh_run_report(report_dir);
    const int sig = o.agree_stop ? o.agree_stop(StopOnSignal::stop_signal()) : StopOnSignal::stop_signal();
    if (sig != 0 && done < o.total) {
      if (o.writes && !checkpointed) {  // else this iteration's checkpoint and report were just written
        checkpoint(done);
        if (!report_dir.empty()) refresh_run_report(report_dir);
      }
      if (next.valid()) next.wait();
      result.stopped_by_signal = sig;
      log_info(o.name + ": stopped by signal " + std::to_string(sig) + " at iteration " + std::to_string(done) +
               "; checkpoint written, --resume continues");
      return result;
    }
  }
  bar.finish();
  return result;
}

}  // namespace p3d::train
