// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/log.h"
#include "data/inspect.h"

namespace p3d::cli {

namespace {

Command add_inspect(CLI::App& app) {
  auto* cmd = app.add_subcommand("inspect", "Summarise one sample of a dataset in the preprocessed format (JSON + PLY files)");
  struct Args {
    std::string data_root, sample, dataset = "front3d", config = "paper", json_path, out_dir;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--data-root", args->data_root, "Dataset root holding <scene_id>/ folders")->required();
  cmd->add_option("--sample", args->sample, "Sample as SCENE_ID/IMAGE_ID")->required();
  cmd->add_option("--dataset", args->dataset, "Format variant")->check(CLI::IsMember({"front3d", "matterport"}))->capture_default_str();
  cmd->add_option("--config", args->config, "Config name (configs/<name>.json) or path")->capture_default_str();
  cmd->add_option("--json", args->json_path, "Write the JSON summary here")->required();
  cmd->add_option("--out", args->out_dir, "Folder for the PLY files")->required();
  return {cmd, [args]() {
    warn_if_reference_blas();
    const Config config = Config::load(args->config);
    data::DatasetOptions options = data::DatasetOptions::from_config(config, data::parse_dataset_kind(args->dataset));
    options.fields = data::kAll & ~data::kHierarchy;
    const data::Dataset dataset(args->data_root, std::vector<std::string>{args->sample}, options);
    const nlohmann::json summary = data::inspect_sample(dataset, 0, args->out_dir);
    write_file_atomic(args->json_path, summary.dump(2) + "\n");
    std::cout << "inspect " << args->sample << ": " << summary["num_instances_2d"] << " 2D instances, "
              << summary["surface_voxels"] << " surface voxels, back-projection hit rate "
              << summary["backprojection_hit_rate"] << ", label agreement "
              << summary["backprojection_label_agreement"] << "\n"
              << "  summary: " << args->json_path << "\n";
    for (const auto& f : summary["files"]) std::cout << "  wrote:   " << f.get<std::string>() << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("inspect", add_inspect);

}  // namespace p3d::cli
