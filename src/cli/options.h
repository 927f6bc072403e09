// SPDX-License-Identifier: MIT
// Options several subcommands share, with one help text each.
#pragma once

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "core/config.h"
#include "data/dataset.h"

namespace p3d::cli {

/// `--dataset front3d|matterport` into `dataset`: the format of --data-root; `fallback` says which
/// holds without it ("the config's data.dataset, else front3d").
void add_dataset_option(CLI::App* cmd, std::string& dataset, const std::string& fallback);

/// The dataset options of `config` (data.*, grid.*, the kind its data.dataset names), of kind
/// `dataset` instead when that is given ("front3d" / "matterport").
data::DatasetOptions dataset_options(const Config& config, const std::string& dataset);

/// `--set KEY=VALUE` (repeatable) into `settings`: the inference settings of `whose` changed for
/// the run (reconstruct::apply_inference_settings).
void add_inference_settings_option(CLI::App* cmd, std::vector<std::string>& settings, const std::string& whose);

}  // namespace p3d::cli
