// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "data/dataset.h"
#include "eval/metrics_2d.h"
#include "model/model2d.h"

namespace p3d::cli {

namespace {

Command add_evaluate_2d(CLI::App& app) {
  auto* cmd = app.add_subcommand("evaluate-2d", "Depth and detection metrics (COCO-style AP) of a 2D model on a file list");
  struct Args {
    std::string model = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt", data_root, list, json_path;
    int64_t max_images = 0;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--model", args->model, "2D model or training checkpoint (default: the shipped model)")->capture_default_str();
  cmd->add_option("--data-root", args->data_root, "Dataset root holding <scene_id>/ folders")->required();
  cmd->add_option("--list", args->list, "File list (scene/image per line)")->required();
  cmd->add_option("--json", args->json_path, "Write the metrics here")->required();
  cmd->add_option("--max-images", args->max_images, "Evaluate at most this many images (0: all)");
  return {cmd, [args]() {
    warn_if_reference_blas();
    nlohmann::json config_json;
    model::Model2d model = model::load_model2d(args->model, &config_json);
    const Config config = Config::from_json(config_json, args->model + ":config_json");
    data::DatasetOptions options = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
    options.fields = data::kAll2d;
    const data::Dataset dataset(args->data_root, args->list, options);
    nlohmann::json metrics = eval::evaluate_model_2d(*model, dataset, args->max_images);
    metrics["model"] = args->model;
    write_file_atomic(args->json_path, metrics.dump(2) + "\n");
    std::cout << "evaluate-2d: " << metrics["num_images"] << " images, depth abs-rel " << metrics["depth_abs_rel"]
              << ", box AP50 " << metrics["box_ap50"] << ", mask AP50 " << metrics["mask_ap50"] << " -> "
              << args->json_path << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("evaluate-2d", add_evaluate_2d);

}  // namespace p3d::cli
