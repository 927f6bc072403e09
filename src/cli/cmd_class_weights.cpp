// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "cli/options.h"
#include "core/atomic_file.h"
#include "core/config.h"
#include "core/labels.h"
#include "data/dataset.h"
#include "model3d/targets.h"

namespace p3d::cli {

namespace {

Command add_class_weights(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "class-weights", "Semantic class weights of the 3D stage (inverse log-frequency of surface voxels) from a file list");
  struct Args {
    std::string config = "cpu", data_root, list = "train_list_3d.txt", json_path, dataset;
    int64_t max_images = 0;
    double c = 1.2, free_space = 0.001;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--config", args->config, "Config name or path (grid and data settings)")->capture_default_str();
  cmd->add_option("--data-root", args->data_root, "Dataset root")->required();
  cmd->add_option("--list", args->list, "File list")->capture_default_str();
  add_dataset_option(cmd, args->dataset, "the config's data.dataset, else front3d");
  cmd->add_option("--max-images", args->max_images, "Count this many images spread evenly over the list (0: all)");
  cmd->add_option("--c", args->c, "c of w = 1 / ln(c + frequency)")->capture_default_str();
  cmd->add_option("--free-space", args->free_space, "Weight of class 0")->capture_default_str();
  cmd->add_option("--json", args->json_path, "Write counts and weights here");
  return {cmd, [args]() {
    const Config config = Config::load(args->config);
    data::DatasetOptions options = dataset_options(config, args->dataset);
    options.fields = data::kGeometry | data::kSegmentation3d;
    const data::Dataset dataset(args->data_root, args->list, options);
    const int64_t classes = config.get_int("model3d.num_classes");
    const auto counts = model3d::count_surface_classes(dataset, classes, args->max_images);
    const auto weights = model3d::inverse_log_frequency_weights(counts, args->c, args->free_space);
    nlohmann::json j;
    j["data_root"] = args->data_root;
    j["list"] = args->list;
    j["images"] = counts.images;
    j["c"] = args->c;
    j["surface_voxels"] = counts.voxels;
    std::vector<double> rounded;
    for (double w : weights) rounded.push_back(std::round(w * 1000) / 1000);
    j["semantic_class_weights"] = rounded;
    if (!args->json_path.empty()) write_file_atomic(args->json_path, j.dump(2) + "\n");
    for (int64_t k = 0; k < classes; ++k)
      std::cout << k << " " << class_name(static_cast<int32_t>(k)) << ": " << counts.voxels[static_cast<size_t>(k)]
                << " voxels, weight " << rounded[static_cast<size_t>(k)] << "\n";
    std::cout << "\"semantic_class_weights\": " << nlohmann::json(rounded).dump() << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("class-weights", add_class_weights);

}  // namespace p3d::cli
