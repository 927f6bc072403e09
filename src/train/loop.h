// SPDX-License-Identifier: MIT
// The training loop both stages share: batches prepared from (seed, iteration) one step ahead on
// a second thread, the step, log rows (losses.csv), checkpoints, validation (validation.jsonl)
// and stopping on SIGINT/SIGTERM with a checkpoint. Each trainer supplies the stage-specific parts.
#pragma once

#include <nlohmann/json.hpp>

#include <chrono>
#include <functional>
#include <future>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/config.h"
#include "core/log.h"

namespace p3d::train {

/// Step decay: base * gamma^(number of steps <= iteration).
double step_lr(double base, const std::vector<int64_t>& steps, double gamma, int64_t iteration);

/// What every trainer reads from its config section (`train2d`, `train3d`; every key required).
struct TrainSchedule {
  int64_t batch_size = 1;
  double learning_rate = 1e-4;
  int64_t iterations = 1;
  std::vector<int64_t> lr_steps;  // learning rate *= lr_gamma at each
  double lr_gamma = 0.1;
  int64_t checkpoint_every = 2000, log_every = 20, validate_every = 10000, validation_images = 200;
  std::string train_list = "train_list_3d.txt", val_list = "val_list_3d.txt";
  uint64_t seed = 0;
  /// Train in float64 (optional key, default false): several times slower, for exactness checks
  /// (data-parallel equality) where float32 rounding would be amplified by Adam in parameters
  /// whose true gradient is zero.
  bool float64 = false;
  /// L2 weight decay of Adam (optional key, default 0): weight_decay x w added to each gradient.
  double weight_decay = 0;

  /// Reads `<section>.*` and checks that the counts are positive.
  void read(const Config& config, const std::string& section);
  /// Learning rate at an iteration (step decay).
  double lr_at(int64_t iteration) const { return step_lr(learning_rate, lr_steps, lr_gamma, iteration); }
};

/// Keeps the header and the rows of iterations <= `iteration` of a losses.csv (rows written after
/// the checkpoint that is resumed from would otherwise appear twice).
void truncate_csv(const std::string& path, int64_t iteration);

/// Writes the header "iteration,lr,<keys...>,seconds_per_iteration" (atomically).
void write_csv_header(const std::string& path, const std::vector<std::string>& keys);

/// Installs a SIGINT/SIGTERM handler while it lives (restoring the previous ones): the first
/// signal is recorded (stop_signal()), a second one takes the default action.
class StopOnSignal {
 public:
  StopOnSignal();
  ~StopOnSignal();
  StopOnSignal(const StopOnSignal&) = delete;
  StopOnSignal& operator=(const StopOnSignal&) = delete;
  /// The signal received since construction, 0 when none.
  static int stop_signal();

 private:
  void (*old_int_)(int) = nullptr;
  void (*old_term_)(int) = nullptr;
};

struct LoopOptions {
  std::string name;  ///< "train-2d", "train-3d": log lines and the progress bar
  int64_t start = 0, total = 0;
  int64_t log_every = 20, checkpoint_every = 1000, validate_every = 1000;
  std::string csv_path, validation_path;
  std::vector<std::string> loss_keys;  ///< the CSV's loss columns; "total" among them
  std::string report_dir;              ///< rewrite its report.html at every checkpoint (empty: none)
  /// False on the ranks > 0 of a data-parallel job: they train but write nothing (no log rows,
  /// checkpoints, validation or report; rank 0 does).
  bool writes = true;
  /// Turns this process's stop signal into the job's (DataParallel::agree_stop), called once per
  /// iteration on every rank; none: the local signal.
  std::function<int(int)> agree_stop;
};

struct LoopResult {
  int64_t iterations_done = 0;
  std::vector<double> logged_totals;  ///< the total of each log row written in this run
  int stopped_by_signal = 0;
};

/// The loop options of a run folder: `out_dir`/losses.csv and validation.jsonl, the schedule's
/// cadences, iterations start .. total.
LoopOptions loop_options(const std::string& name, const TrainSchedule& schedule, const std::string& out_dir,
                         int64_t start, int64_t total, std::vector<std::string> loss_keys);

/// Runs iterations options.start .. options.total - 1:
///   prepare(it) -> Batch (on a second thread, one iteration ahead; must derive every random
///     choice from it so that a resumed run replays the same batches);
///   step(batch, it) -> {loss key: value} plus the learning rate used under key "lr";
///   checkpoint(done) every checkpoint_every iterations, at the end and on a stop signal (then
///     report_dir's report.html is rewritten, after that iteration's validation);
///   validate(done) -> a JSON row (nullopt: none) every validate_every iterations and at the end.
template <class Batch>
LoopResult run_training_loop(const LoopOptions& o, const std::function<Batch(int64_t)>& prepare,
                             const std::function<std::map<std::string, double>(Batch&, int64_t)>& step,
                             const std::function<void(int64_t)>& checkpoint,
                             const std::function<std::optional<nlohmann::json>(int64_t)>& validate);

}  // namespace p3d::train

#include "train/loop_impl.h"
