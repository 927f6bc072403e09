// SPDX-License-Identifier: MIT
#include <filesystem>
#include <iostream>

#include "cli/commands.h"
#include "core/atomic_file.h"
#include "core/config.h"
#include "core/error.h"
#include "core/log.h"
#include "data/dataset.h"
#include "eval/panoptic_quality.h"
#include "eval/prediction.h"
#include "eval/report.h"
#include "eval/resolution.h"

namespace p3d::cli {

namespace {

Command add_evaluate(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "evaluate", "Panoptic reconstruction quality (PRQ / RSQ / RRQ) of predictions against the ground truth");
  struct Args {
    std::string gt_root, pred_root, list, dataset = "front3d", config = "paper", json_path, markdown_path;
    std::string pred_format = "npz";
    double voxel_size = 0;  // 0: the paper's resolution of the dataset
    bool oracle = false, reference_dilation = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--gt-root", args->gt_root, "Ground-truth dataset root (preprocessed format)")->required();
  cmd->add_option("--pred-root", args->pred_root,
                  "Predictions: <pred-root>/<scene_id>/prediction_<image_id>.npz (keys distance, semantic, instance)");
  cmd->add_option("--list", args->list, "File list of scene_id/image_id lines (path, or relative to --gt-root)")
      ->required();
  cmd->add_option("--dataset", args->dataset, "front3d (ceiling ignored) or matterport (ceiling counted)")
      ->check(CLI::IsMember({"front3d", "matterport"}))
      ->capture_default_str();
  cmd->add_option("--config", args->config, "Config name (configs/<name>.json) or path")->capture_default_str();
  cmd->add_option("--json", args->json_path, "Write the results (with per-image results) here");
  cmd->add_option("--markdown", args->markdown_path, "Write the tables as markdown here");
  cmd->add_option("--pred-format", args->pred_format,
                  "npz: prediction volumes; ply: meshes in camera space with semantic/instance vertex properties, "
                  "voxelized")
      ->check(CLI::IsMember({"npz", "ply"}))
      ->capture_default_str();
  cmd->add_option("--voxel-size", args->voxel_size,
                  "Evaluation resolution in metres, a multiple of the data's (default: the paper's, 0.03 for "
                  "front3d, 0.06 for matterport; coarser grids take each block's voxel nearest to the surface)")
      ->check(CLI::PositiveNumber);
  cmd->add_flag("--oracle", args->oracle, "Evaluate the ground truth against itself (a self-check: gives 100)");
  cmd->add_flag("--reference-dilation", args->reference_dilation,
                "Dilate with the reference script's shifted offsets {0,1,2}^3 instead of {-1,0,1}^3");
  return {cmd, [args]() {
    P3D_CHECK_INPUT(args->oracle != !args->pred_root.empty(), "evaluate: give exactly one of --pred-root and --oracle");
    // A mistyped root would score every image as an empty prediction: 0 everywhere, and a warning per image.
    P3D_CHECK_INPUT(args->oracle || std::filesystem::is_directory(args->pred_root), "--pred-root ", args->pred_root,
                    ": no such folder");
    const Config config = Config::load(args->config);
    const data::DatasetKind kind = data::parse_dataset_kind(args->dataset);
    data::DatasetOptions options = data::DatasetOptions::from_config(config, kind);
    options.fields = data::kGeometry | data::kSegmentation3d;
    options.keep_all_instances3d = true;  // every GT instance, not only the 2D targets
    data::Dataset dataset(args->gt_root, args->list, options);
    P3D_CHECK_INPUT(dataset.size() > 0, args->list, ": the file list is empty");
    // With the ground-truth depth (the dataset ships it) the geometry is split into what the
    // camera observed and the occluded rest (eval::GeometryCounts); without it, not.
    const std::string& first = dataset.name(0);
    const bool with_depth =
        std::filesystem::exists(data::sample_paths(kind, args->gt_root, first.substr(0, first.find('/')),
                                                   first.substr(first.find('/') + 1))
                                    .depth);
    if (with_depth) {
      options.fields |= data::kDepth;
      dataset = data::Dataset(args->gt_root, args->list, options);
    }
    const auto& gd = options.grid.grid_dims;
    const std::array<int64_t, 3> dims{gd[0], gd[1], gd[2]};

    const double voxel_size =
        args->voxel_size > 0 ? args->voxel_size : eval::default_evaluation_voxel_size(args->dataset);
    const int factor = eval::evaluation_factor(voxel_size, options.grid.voxel_size, dims);
    const eval::PredictionFormat format =
        args->pred_format == "ply" ? eval::PredictionFormat::kPly : eval::PredictionFormat::kNpz;

    eval::PanopticQualityOptions quality = eval::PanopticQualityOptions::for_dataset(args->dataset);
    quality.reference_dilation(args->reference_dilation);
    eval::PanopticAccumulator acc(quality);
    Progress progress("evaluate", static_cast<int64_t>(dataset.size()));
    for (size_t i = 0; i < dataset.size(); ++i) {
      const data::Sample s = dataset.load(i);
      const eval::PanopticVolume gt = eval::downsample_volume({s.distance, s.semantic3d, s.instance3d}, factor);
      const torch::Tensor mask = eval::downsample_mask(s.frustum_mask, factor);
      geometry::FrustumGridOptions go = options.grid;
      go.intrinsics = s.depth_intrinsics;
      const geometry::FrustumGrid grid(go);
      const geometry::FrustumGrid eval_grid = grid.downsampled(factor);
      const torch::Tensor observed = with_depth ? eval::observed_region(eval_grid, s.depth) : torch::Tensor();
      std::vector<double> slice_depth;  // camera depth of each z slice's voxel centres
      if (with_depth)
        for (int64_t k = 0; k < eval_grid.grid_dims()[2]; ++k)
          slice_depth.push_back(eval_grid.grid_to_camera({0.0, 0.0, static_cast<double>(k)})[2]);
      if (args->oracle) {
        acc.add(eval::evaluate_image(gt, &gt, mask, quality, s.name, observed, slice_depth));
      } else {
        const std::string path = eval::prediction_path(args->pred_root, s.name, format);
        if (std::filesystem::exists(path)) {
          const eval::PanopticVolume pred = eval::read_prediction_for_evaluation(path, format, grid, factor);
          acc.add(eval::evaluate_image(gt, &pred, mask, quality, s.name, observed, slice_depth));
        } else {
          log_warning(str_cat(s.name, ": no prediction at ", path, ": evaluated as an empty prediction"));
          acc.add(eval::evaluate_image(gt, nullptr, mask, quality, s.name, observed, slice_depth));
        }
      }
      progress.advance();
    }
    progress.finish();
    std::cout << "evaluated at " << voxel_size * 100 << " cm"
              << (factor > 1 ? str_cat(" (", factor, "x", factor, "x", factor, " blocks of the data grid)") : "")
              << "\n"
              << eval::results_text(acc);
    if (!args->json_path.empty()) {
      nlohmann::json j = eval::results_json(acc);
      j["options"]["voxel_size"] = voxel_size;
      j["options"]["pred_format"] = args->oracle ? "oracle" : args->pred_format;
      write_file_atomic(args->json_path, j.dump(2) + "\n");
      std::cout << "results: " << args->json_path << "\n";
    }
    if (!args->markdown_path.empty()) {
      write_file_atomic(args->markdown_path,
                        str_cat("Evaluated at ", voxel_size * 100, " cm.\n\n", eval::results_markdown(acc)));
      std::cout << "tables:  " << args->markdown_path << "\n";
    }
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("evaluate", add_evaluate);

}  // namespace p3d::cli
