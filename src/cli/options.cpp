// SPDX-License-Identifier: MIT
#include "cli/options.h"

#include "reconstruct/model_file.h"

namespace p3d::cli {

void add_dataset_option(CLI::App* cmd, std::string& dataset, const std::string& fallback) {
  cmd->add_option("--dataset", dataset, "front3d or matterport: the format of --data-root (default: " + fallback + ")")
      ->check(CLI::IsMember({"front3d", "matterport"}));
}

data::DatasetOptions dataset_options(const Config& config, const std::string& dataset) {
  data::DatasetOptions options = data::DatasetOptions::from_config(config);
  if (!dataset.empty()) options.kind = data::parse_dataset_kind(dataset);
  return options;
}

void add_inference_settings_option(CLI::App* cmd, std::vector<std::string>& settings, const std::string& whose) {
  std::string keys;
  for (const std::string& k : reconstruct::inference_setting_keys()) keys += (keys.empty() ? "" : ", ") + k;
  cmd->add_option("--set", settings, "KEY=VALUE: an inference setting of " + whose + " (repeatable): " + keys);
}

}  // namespace p3d::cli
