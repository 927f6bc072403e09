// SPDX-License-Identifier: MIT
// The training report: one self-contained HTML page (uPlot embedded) of the curves of one or more
// run folders (`panoptic3d report`, rewritten by the trainers at every checkpoint).
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <vector>

namespace p3d::train {

/// True when the build embedded uPlot (viewer/node_modules present at configure time).
bool report_available();

/// What the page shows of one run folder: losses.csv (header + numeric rows), validation.jsonl
/// (one JSON object per line), config.json, command.txt. A damaged CSV row or JSONL line is left
/// out and named in `errors` ("RUN/losses.csv line 7: ..."), as is a damaged config.json. Throws
/// InputError when `dir` is no folder or holds neither losses.csv nor validation.jsonl.
nlohmann::json read_run_logs(const std::string& dir);

/// The page of `run_dirs` (their curves overlaid when several).
std::string build_report_html(const std::vector<std::string>& run_dirs);

/// Writes the page atomically to `out`.
void write_report(const std::vector<std::string>& run_dirs, const std::string& out);

/// Appends the command line of a run part to RUN/command.txt (the report shows it).
void append_run_command(const std::string& dir, const std::string& command);

/// The command line that the next training loop of this process appends to its run folder's
/// command.txt when it starts, i.e. once the config, data and checkpoint checks have passed (a
/// refused command leaves no line). The CLI sets it; empty (the default): nothing is appended.
void set_run_command(const std::string& command);
/// Appends the command set by set_run_command (if any) to RUN/command.txt, once per process.
void append_pending_run_command(const std::string& dir);

/// Rewrites RUN/report.html (the trainers, after each checkpoint). Never throws: a failure is a
/// warning in the log, training goes on; nothing is written when the build has no uPlot.
void refresh_run_report(const std::string& dir);

}  // namespace p3d::train
