// SPDX-License-Identifier: MIT
// panoptic3d predict-2d: the 2D stage on one photo — depth, instances and (optionally) θ as files.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <iostream>

#include "cli/commands.h"
#include "cli/photo_outputs.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/resources.h"
#include "data/dataset.h"
#include "data/tensor_convert.h"
#include "io/exr.h"
#include "io/image.h"
#include "io/npy.h"
#include "model2d/model2d.h"

namespace p3d::cli {

namespace {

Command add_predict_2d(CLI::App& app) {
  auto* cmd = app.add_subcommand("predict-2d", "Run the 2D stage on one photo: depth, instances and θ as files");
  struct Args {
    std::string image, model = resource_path("models/model2d_cpu.pt"), out;
    int64_t max_detections = 0;
    double score_threshold = -1;
    bool theta = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("image", args->image, "RGB photo (PNG or JPEG); resized to the model's image size")->required();
  cmd->add_option("--model", args->model, "2D model or training checkpoint (default: the shipped model)")->capture_default_str();
  cmd->add_option("--out", args->out, "Folder to write the results to (created)")->required();
  cmd->add_option("--score-threshold", args->score_threshold,
                  "Keep detections scoring at least this (default: the model's model2d.detection.score_threshold)");
  cmd->add_option("--max-detections", args->max_detections,
                  "Detections per image (default: the model's model2d.detection.max_detections)");
  cmd->add_flag("--theta", args->theta, "Also write θ, the features lifted to 3D, as theta.npy [C, h, w] float32");
  return {cmd, [args]() {
    warn_if_reference_blas();
    nlohmann::json config_json;
    model2d::Model2d model = model2d::load_model2d(args->model, &config_json);
    const Config config = Config::from_json(config_json, args->model + ":config_json");
    const data::DatasetOptions data = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
    auto& detection = model->detection->options;
    if (args->score_threshold >= 0) detection.score_threshold = args->score_threshold;
    if (args->max_detections > 0) detection.max_detections = args->max_detections;
    bool resized = false;
    const torch::Tensor rgb = load_photo(args->image, data.image_width, data.image_height, &resized, "predict-2d");
    model->eval();
    const model2d::Prediction2d p = model->predict(data::normalize_rgb(rgb).unsqueeze(0)).at(0);

    make_directories(args->out);
    const std::filesystem::path out(args->out);
    const torch::Tensor depth = p.depth.contiguous();
    io::ImageF depth_img(static_cast<int>(depth.size(1)), static_cast<int>(depth.size(0)), 1);
    std::copy(depth.data_ptr<float>(), depth.data_ptr<float>() + depth.numel(), depth_img.data.begin());
    io::write_exr_depth((out / "depth.exr").string(), depth_img);
    io::write_png((out / "depth.png").string(), depth_preview(depth));

    const auto& det = p.detections;
    const int64_t D = det.scores.size(0);
    const torch::Tensor ids = D > 0 ? instance_map(p.masks, det.scores) : torch::zeros({rgb.size(0), rgb.size(1)}, torch::kLong);
    io::Image16 id_img(static_cast<int>(rgb.size(1)), static_cast<int>(rgb.size(0)), 1);
    io::Image8 class_img(id_img.width, id_img.height, 1);
    const torch::Tensor labels_of_pixel =
        torch::cat({torch::zeros({1}, torch::kLong), det.labels.to(torch::kLong)}).index({ids});
    const auto id_a = ids.accessor<int64_t, 2>();
    const auto cls_a = labels_of_pixel.accessor<int64_t, 2>();
    std::vector<int64_t> pixels(static_cast<size_t>(D), 0);
    for (int y = 0; y < id_img.height; ++y)
      for (int x = 0; x < id_img.width; ++x) {
        id_img.at(y, x) = static_cast<uint16_t>(id_a[y][x]);
        class_img.at(y, x) = static_cast<uint8_t>(cls_a[y][x]);
        if (id_a[y][x] > 0) ++pixels[static_cast<size_t>(id_a[y][x] - 1)];
      }
    io::write_png((out / "instances.png").string(), id_img);
    io::write_png((out / "semantics.png").string(), class_img);
    io::write_png((out / "overlay.png").string(), overlay(rgb, ids, det.boxes.contiguous()));
    if (args->theta) io::write_npy((out / "theta.npy").string(), data::tensor_to_ndarray(p.theta));

    nlohmann::json instances = nlohmann::json::array();
    for (int64_t d = 0; d < D; ++d) {
      const auto label = det.labels[d].item<int64_t>();
      const torch::Tensor b = det.boxes[d];
      instances.push_back({{"id", d + 1},
                           {"class", label},
                           {"name", class_name(static_cast<int32_t>(label))},
                           {"score", det.scores[d].item<double>()},
                           {"box", {b[0].item<double>(), b[1].item<double>(), b[2].item<double>(), b[3].item<double>()}},
                           {"pixels", pixels[static_cast<size_t>(d)]}});
    }
    const nlohmann::json summary = {{"image", args->image},
                                    {"model", args->model},
                                    {"width", rgb.size(1)},
                                    {"height", rgb.size(0)},
                                    {"resized", resized},
                                    {"depth_width", depth.size(1)},
                                    {"depth_height", depth.size(0)},
                                    {"score_threshold", detection.score_threshold},
                                    {"max_detections", detection.max_detections},
                                    {"instances", instances}};
    write_file_atomic((out / "instances.json").string(), summary.dump(2) + "\n");
    std::cout << "predict-2d: " << D << " instances, depth " << depth.min().item<double>() << "–"
              << depth.max().item<double>() << " m -> " << args->out << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("predict-2d", add_predict_2d);

}  // namespace p3d::cli
