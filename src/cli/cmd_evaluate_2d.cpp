// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "cli/options.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "core/resources.h"
#include "data/dataset.h"
#include "eval/metrics_2d.h"
#include "model2d/model2d.h"

namespace p3d::cli {

namespace {

Command add_evaluate_2d(CLI::App& app) {
  auto* cmd = app.add_subcommand("evaluate-2d", "Depth and detection metrics (COCO-style AP) of a 2D model on a file list");
  struct Args {
    std::string model = resource_path("models/model2d_cpu.pt"), data_root, list, json_path, dataset;
    int64_t max_images = 0, max_detections = 0;
    double score_threshold = -1;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--model", args->model, "2D model or training checkpoint (default: the shipped model)")->capture_default_str();
  cmd->add_option("--data-root", args->data_root, "Dataset root holding <scene_id>/ folders")->required();
  cmd->add_option("--list", args->list, "File list (scene/image per line)")->required();
  add_dataset_option(cmd, args->dataset, "the model config's data.dataset, else front3d");
  cmd->add_option("--json", args->json_path, "Write the metrics here")->required();
  cmd->add_option("--max-images", args->max_images, "Evaluate this many images spread evenly over the list (0: all)");
  cmd->add_option("--score-threshold", args->score_threshold,
                  "Keep detections scoring at least this (default: the model's model2d.detection.score_threshold)");
  cmd->add_option("--max-detections", args->max_detections,
                  "Detections per image (default: the model's model2d.detection.max_detections)");
  return {cmd, [args]() {
    warn_if_reference_blas();
    nlohmann::json config_json;
    model2d::Model2d model = model2d::load_model2d(args->model, &config_json);
    const Config config = Config::from_json(config_json, args->model + ":config_json");
    data::DatasetOptions options = dataset_options(config, args->dataset);
    options.fields = data::kAll2d;
    const data::Dataset dataset(args->data_root, args->list, options);
    // COCO-style evaluations usually rank every detection above a low threshold (0.05, up to
    // 100 per image); the model's own settings are what the 3D stage receives.
    auto& detection = model->detection->options;
    if (args->score_threshold >= 0) detection.score_threshold = args->score_threshold;
    if (args->max_detections > 0) detection.max_detections = args->max_detections;
    nlohmann::json metrics = eval::evaluate_model_2d(*model, dataset, args->max_images);
    metrics["model"] = args->model;
    metrics["score_threshold"] = detection.score_threshold;
    metrics["max_detections"] = detection.max_detections;
    write_file_atomic(args->json_path, metrics.dump(2) + "\n");
    std::cout << "evaluate-2d: " << metrics["num_images"] << " images, depth abs-rel " << metrics["depth_abs_rel"]
              << " (median-scaled " << metrics["depth_abs_rel_median_scaled"] << "), box AP50 " << metrics["box_ap50"]
              << ", mask AP50 " << metrics["mask_ap50"] << " -> " << args->json_path << "\n";
    return 0;
  }};
}

// Next to evaluate-2d, which reads what it writes (and to keep LibTorch-including files few).
Command add_export_2d(CLI::App& app) {
  auto* cmd = app.add_subcommand("export-2d", "Write a 2D model file (weights + config, float16 by default) from a training checkpoint");
  struct Args {
    std::string checkpoint, out;
    bool float32 = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--checkpoint", args->checkpoint, "Training checkpoint (RUN_DIR/checkpoint.pt) or model file")->required();
  cmd->add_option("--out", args->out, "Model file to write (e.g. models/model2d_cpu.pt)")->required();
  cmd->add_flag("--float32", args->float32, "Keep float32 weights (default: float16, half the size)");
  return {cmd, [args]() {
    nlohmann::json config_json;
    model2d::Model2d model = model2d::load_model2d(args->checkpoint, &config_json);
    model2d::save_model2d(model, config_json, args->out, args->float32 ? torch::kFloat : torch::kHalf);
    int64_t n = 0;
    for (const auto& p : model->parameters()) n += p.numel();
    std::cout << "export-2d: " << n << " parameters (" << (args->float32 ? "float32" : "float16") << ") -> " << args->out
              << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("evaluate-2d", add_evaluate_2d);
P3D_REGISTER_COMMAND("export-2d", add_export_2d);

}  // namespace p3d::cli
