// SPDX-License-Identifier: MIT
#include "reconstruct/evaluate_dataset.h"

#include <algorithm>
#include <optional>

#include "core/log.h"
#include "eval/report.h"
#include "eval/resolution.h"

namespace p3d::reconstruct {

int evaluation_grid_factor(const Config& config, data::DatasetKind kind) {
  const int model = static_cast<int>(config.get_int("model3d.grid_factor"));
  const double data_voxel = config.get_double("grid.voxel_size");
  const auto dims = config.get_int_list("grid.dims", 3);
  const int paper = eval::evaluation_factor(eval::default_evaluation_voxel_size(data::dataset_kind_name(kind)), data_voxel,
                                            {dims[0], dims[1], dims[2]});
  return std::max(model, paper);
}

data::DatasetOptions evaluation_dataset_options(data::DatasetOptions base) {
  base.fields = data::kAll2d | data::kGeometry | data::kSegmentation3d;
  base.shuffle_instance_ids = false;
  base.keep_all_instances3d = true;
  return base;
}

GivenInstances ground_truth_instances(const data::Sample& s) {
  const auto K = static_cast<int64_t>(s.instances2d.size());
  GivenInstances given;
  given.boxes = torch::zeros({K, 4});
  given.labels = torch::zeros({K}, torch::kLong);
  for (int64_t k = 0; k < K; ++k) {
    const auto& b = s.instances2d[static_cast<size_t>(k)].box;
    given.boxes[k] = torch::tensor({b[0], b[1], b[2] + 1.0f, b[3] + 1.0f});
    given.labels[k] = s.instances2d[static_cast<size_t>(k)].semantic;
  }
  given.masks = K > 0 ? s.instance_masks2d : torch::zeros({0, s.color.size(1), s.color.size(2)}, torch::kBool);
  return given;
}

Reconstruction run_on_sample(Reconstructor& rec, const data::Sample& s, const EvaluationMethod& method, uint64_t seed) {
  const torch::Tensor depth = method.ground_truth_depth ? s.depth : torch::Tensor();
  const GivenInstances given = method.ground_truth_instances ? ground_truth_instances(s) : GivenInstances();
  return rec.run(s.color, s.intrinsics, /*with_mesh=*/false, seed, depth, method.method, given);
}

eval::PanopticAccumulator evaluate_on_dataset(Reconstructor& rec, const data::Dataset& dataset,
                                              const std::vector<size_t>& picks, const EvaluationMethod& method,
                                              const std::string& progress) {
  const data::DatasetKind kind = dataset.options().kind;
  const int model_factor = static_cast<int>(rec.config().get_int("model3d.grid_factor"));
  const int factor = evaluation_grid_factor(rec.config(), kind);
  TORCH_CHECK(factor % model_factor == 0, "evaluate_on_dataset: evaluation factor ", factor,
              " is no multiple of the model grid's ", model_factor);
  eval::PanopticAccumulator acc(eval::PanopticQualityOptions::for_dataset(data::dataset_kind_name(kind)));
  std::optional<Progress> bar;
  if (!progress.empty()) bar.emplace(progress, static_cast<int64_t>(picks.size()));
  for (size_t i : picks) {
    if (bar) bar->advance();
    const std::optional<data::Sample> s = dataset.try_load(i);
    if (!s) continue;
    const Reconstruction r = run_on_sample(rec, *s, method, /*seed=*/i);
    const eval::PanopticVolume gt = eval::downsample_volume({s->distance, s->semantic3d, s->instance3d}, factor);
    const eval::PanopticVolume pred = factor == model_factor ? r.panoptic.volume
                                                             : eval::downsample_volume(r.panoptic.volume, factor / model_factor);
    const torch::Tensor observed =
        eval::observed_region(data_grid(rec.config(), s->depth_intrinsics).downsampled(factor), s->depth);
    acc.add(eval::evaluate_image(gt, &pred, eval::downsample_mask(s->frustum_mask, factor), acc.options(), s->name,
                                 observed));
  }
  if (bar) bar->finish();
  return acc;
}

nlohmann::json summary_json(const eval::PanopticAccumulator& acc) {
  nlohmann::json j = eval::summary_json(acc.summary());
  j["num_images"] = acc.images().size();
  const eval::GeometryCounts& g = acc.geometry_totals();
  j["geometry_precision"] = 100 * g.precision();
  j["geometry_recall"] = 100 * g.recall();
  j["geometry_f1"] = 100 * g.f1();
  if (g.split) {
    j["geometry_observed_f1"] = 100 * g.observed.f1();
    j["geometry_occluded_f1"] = 100 * g.occluded().f1();
  }
  return j;
}

}  // namespace p3d::reconstruct
