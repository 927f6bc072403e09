// SPDX-License-Identifier: MIT
// The shipped panoptic models (models/panoptic_cpu.pt, its IC baseline) on the shipped bedroom sample, a room of
// another seed than the training set: it loads as the config it was trained with in float32, with the iterations
// it was trained for, reconstructs deterministically and reaches the PRQ / RSQ / RRQ measured when
// it was committed (README, "The shipped 3D model"), so a change to the reader, the lifting, the
// network or the fusion that breaks it does not pass unnoticed.
#include <gtest/gtest.h>
#include <torch/types.h>

#include <iostream>
#include <string>

#include "core/config.h"
#include "core/error.h"
#include "data/dataset.h"
#include "eval/panoptic_quality.h"
#include "eval/resolution.h"
#include "model2d/model2d.h"
#include "reconstruct/evaluate_dataset.h"
#include "reconstruct/model_file.h"
#include "reconstruct/reconstruct.h"
#include "sparse/ops.h"

using namespace p3d;

namespace {
const std::string kModel = std::string(P3D_SOURCE_DIR) + "/models/panoptic_cpu.pt";
const std::string kModel2d = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt";
// Both views of a room rendered as the training data is (data/samples/README.md).
const std::string kSample = std::string(P3D_SAMPLES_DIR) + "/front3d-bedroom";

// The frozen 2D stage inside a panoptic model file is the shipped 2D model, weight for weight.
void expect_shipped_2d_stage(const reconstruct::PanopticModel& m) {
  const model2d::Model2d shipped2d = model2d::load_model2d(kModel2d);
  const auto mine = m.model2d->named_parameters(), theirs = shipped2d->named_parameters();
  ASSERT_EQ(mine.size(), theirs.size());
  for (const auto& p : mine) EXPECT_TRUE(torch::equal(p.value(), theirs[p.key()])) << p.key();
}

data::Dataset sample_dataset(const Config& config) {
  return data::Dataset(kSample, "train_list_3d.txt",
                       reconstruct::evaluation_dataset_options(
                           data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d)));
}

// A shipped model file as its test scores it: the config and iterations it was trained with, the
// shipped 2D stage inside, the 3D products in float32 (the same numbers on every CPU).
reconstruct::PanopticModel load_shipped_float32(const std::string& path, const std::string& config_name,
                                                int64_t trained_iterations) {
  reconstruct::PanopticModel m = reconstruct::load_panoptic_model(path);
  EXPECT_EQ(m.config["name"], config_name);
  EXPECT_EQ(m.trained_iterations, trained_iterations);
  m.model3d->options.bf16_inference = false;
  expect_shipped_2d_stage(m);
  return m;
}

// PRQ / RSQ / RRQ of the model as it is set on both views of the sample.
nlohmann::json quality_on_sample(const reconstruct::PanopticModel& m, const std::string& path) {
  const Config config = Config::from_json(m.config, path);
  reconstruct::Reconstructor rec(m.model2d, m.model3d, config);
  const data::Dataset ds = sample_dataset(config);
  EXPECT_EQ(ds.size(), 2u);
  return reconstruct::summary_json(reconstruct::evaluate_on_dataset(rec, ds, {0, 1}, {}));
}
}  // namespace

TEST(ShippedModel3d, LoadsAndReachesItsMeasuredQualityOnTheSample) {
  reconstruct::PanopticModel m = load_shipped_float32(kModel, "cpu", 10000);
  // The inference settings tuned on the validation list (export-3d --set) travel in the file.
  EXPECT_EQ(m.config["model3d"]["lift_score_threshold"].get<double>(), 0.3);
  for (const auto& p : m.model3d->parameters()) ASSERT_EQ(p.scalar_type(), torch::kFloat);
  // Its config asks for bfloat16 products where the CPU has AVX512_BF16; the numbers below are
  // float32's, the same on every CPU (Bf16InferenceAgreesWithFloat32OnTheSample compares the two).
  EXPECT_EQ(m.config["model3d"]["inference_precision"], "bfloat16");
  const nlohmann::json q = quality_on_sample(m, kModel);
  std::cout << "shipped 3D model on the bedroom sample: " << q.dump() << "\n";
  // Measured when committed, both views, float32, instances classed by their detections:
  // PRQ 18.38, RSQ 25.27, RRQ 36.11; stuff 24.45 / 24.45 / 50.00; things 15.34 / 25.68 / 29.17.
  // The bounds leave room for rounding on other CPUs only. An untrained 3D stage matches nothing:
  // PRQ 0.
  EXPECT_NEAR(q["prq"].get<double>(), 18.38, 0.5) << q.dump();
  EXPECT_NEAR(q["rrq"].get<double>(), 36.11, 0.01) << q.dump();
  EXPECT_NEAR(q["prq_stuff"].get<double>(), 24.45, 1.5) << q.dump();
  EXPECT_NEAR(q["rrq_stuff"].get<double>(), 50.0, 0.01) << q.dump();
  EXPECT_NEAR(q["prq_things"].get<double>(), 15.34, 0.5) << q.dump();
  EXPECT_NEAR(q["rrq_things"].get<double>(), 29.17, 0.01) << q.dump();
  // The reference code's fusion on the same model: the semantic head's majority class.
  m.model3d->options.instance_class_from_detection = false;
  const nlohmann::json qm = quality_on_sample(m, kModel);
  std::cout << "with the majority class: " << qm.dump() << "\n";
  // Measured: PRQ 11.00, things 4.28 (RRQ things 10.00): the semantic head's majority labels
  // fewer objects right than their detections do.
  EXPECT_NEAR(qm["prq"].get<double>(), 11.00, 0.5) << qm.dump();
  EXPECT_NEAR(qm["prq_things"].get<double>(), 4.28, 0.5) << qm.dump();
  EXPECT_NEAR(qm["rrq_things"].get<double>(), 10.0, 0.01) << qm.dump();
  m.model3d->options.instance_class_from_detection = true;
  // Deterministic: the same photo twice gives the same volumes.
  const Config config = Config::from_json(m.config, kModel);
  reconstruct::Reconstructor rec(m.model2d, m.model3d, config);
  const data::Sample s = sample_dataset(config).load(0);
  const auto a = rec.run(s.color, s.intrinsics, false, 0), b = rec.run(s.color, s.intrinsics, false, 0);
  EXPECT_TRUE(torch::equal(a.panoptic.volume.distance, b.panoptic.volume.distance));
  EXPECT_TRUE(torch::equal(a.panoptic.volume.instance, b.panoptic.volume.instance));
  EXPECT_EQ(a.panoptic.instance_classes, b.panoptic.instance_classes);
}

// The "w/o instance propagation + IC" baseline shipped beside it (models/panoptic_cpu_ic.pt; the
// paper-tables row): the same data, 2D model, schedule and seed without the instance channels,
// its instances from clustering, so it scores far fewer objects right on the same sample.
TEST(ShippedModel3d, InstanceClusteringBaselineReachesItsMeasuredQualityOnTheSample) {
  const std::string path = std::string(P3D_SOURCE_DIR) + "/models/panoptic_cpu_ic.pt";
  const reconstruct::PanopticModel m = load_shipped_float32(path, "cpu_5k_ic", 5000);
  EXPECT_FALSE(m.model3d->options.use_instances);
  const nlohmann::json q = quality_on_sample(m, path);
  std::cout << "IC baseline on the bedroom sample: " << q.dump() << "\n";
  // Measured when committed, both views, float32: PRQ 9.23, RSQ 18.24, RRQ 19.05; stuff 23.19 /
  // 23.19 / 50.00; things 2.25 / 15.77 / 3.57 (the full model: 18.38, things 15.34).
  EXPECT_NEAR(q["prq"].get<double>(), 9.23, 0.5) << q.dump();
  EXPECT_NEAR(q["rrq"].get<double>(), 19.05, 0.01) << q.dump();
  EXPECT_NEAR(q["prq_stuff"].get<double>(), 23.19, 1.5) << q.dump();
  EXPECT_NEAR(q["prq_things"].get<double>(), 2.25, 0.5) << q.dump();
  EXPECT_NEAR(q["rrq_things"].get<double>(), 3.57, 0.01) << q.dump();
}

// bfloat16 products (model3d.inference_precision / `reconstruct --precision bfloat16`) on the
// same photo: where the CPU has AVX512_BF16, nearly the same volume (the surface voxels, their
// labels, the distances) and the same matches; elsewhere the float32 volume bit for bit.
TEST(ShippedModel3d, Bf16InferenceAgreesWithFloat32OnTheSample) {
  reconstruct::PanopticModel m = reconstruct::load_panoptic_model(kModel);
  const Config config = Config::from_json(m.config, kModel);
  ASSERT_TRUE(m.model3d->options.bf16_inference);  // the shipped config: bfloat16 where the CPU has it
  reconstruct::Reconstructor rec(m.model2d, m.model3d, config);
  const data::Dataset ds = sample_dataset(config);
  const data::Sample s = ds.load(0);
  m.model3d->options.bf16_inference = false;
  const auto exact = rec.run(s.color, s.intrinsics, false, 0);
  const nlohmann::json q32 = reconstruct::summary_json(reconstruct::evaluate_on_dataset(rec, ds, {0}, {}));
  m.model3d->options.bf16_inference = true;
  const auto reduced = rec.run(s.color, s.intrinsics, false, 0);
  const nlohmann::json q16 = reconstruct::summary_json(reconstruct::evaluate_on_dataset(rec, ds, {0}, {}));
  const auto& a = exact.panoptic.volume;
  const auto& b = reduced.panoptic.volume;
  if (!sparse::bf16_inference_available()) {
    EXPECT_TRUE(torch::equal(a.distance, b.distance));
    EXPECT_TRUE(torch::equal(a.semantic, b.semantic));
    EXPECT_TRUE(torch::equal(a.instance, b.instance));
    return;
  }
  EXPECT_FALSE(torch::equal(a.distance, b.distance));  // the bf16 kernels did run
  const torch::Tensor surface_a = a.distance.lt(1.0), surface_b = b.distance.lt(1.0);
  const torch::Tensor either = surface_a.logical_or(surface_b);
  const double n = either.sum().item<double>();
  ASSERT_GT(n, 1000);
  EXPECT_GT(surface_a.logical_and(surface_b).sum().item<double>() / n, 0.98);
  EXPECT_GT(a.semantic.eq(b.semantic).logical_and(either).sum().item<double>() / n, 0.98);
  EXPECT_LT((a.distance - b.distance).abs().mean().item<double>(), 0.02);
  std::cout << "bf16 vs float32: " << n << " surface voxels, same surface "
            << surface_a.logical_and(surface_b).sum().item<double>() / n << ", same class "
            << a.semantic.eq(b.semantic).logical_and(either).sum().item<double>() / n
            << ", mean |distance difference| " << (a.distance - b.distance).abs().mean().item<double>()
            << " voxels; PRQ " << q32["prq"] << " -> " << q16["prq"] << "\n";
  EXPECT_NEAR(q16["prq"].get<double>(), q32["prq"].get<double>(), 0.5);
  EXPECT_EQ(q16["rrq"].get<double>(), q32["rrq"].get<double>());
}

// The oracle inputs of `paper-tables --oracle-instances`: ground-truth depth and 2D instance
// masks lifted in place of the 2D stage's. Back-projected without the 3D stage, every ground-truth
// object comes out as the instance of its channel (given order), with its class, on voxels of
// that object (at least half of them; objects touch at 6 cm): thing PRQ above 20 (43 on view 0000).
TEST(ShippedModel3d, GroundTruthInstancesTakeTheirChannelsAndLandOnTheirObjects) {
  reconstruct::PanopticModel m = reconstruct::load_panoptic_model(kModel);
  const Config config = Config::from_json(m.config, kModel);
  reconstruct::Reconstructor rec(m.model2d, m.model3d, config);
  const data::Dataset ds = sample_dataset(config);
  const data::Sample s = ds.load(0);
  const auto K = static_cast<int64_t>(s.instances2d.size());
  ASSERT_GE(K, 3);
  reconstruct::GivenInstances given = reconstruct::ground_truth_instances(s);
  const auto r = rec.run(s.color, s.intrinsics, false, 0, s.depth, reconstruct::Method::kBackprojection, given);
  ASSERT_EQ(static_cast<int64_t>(r.channels.size()), K);
  for (int64_t k = 0; k < K; ++k) EXPECT_EQ(r.channels[static_cast<size_t>(k)], k + 1);
  // Each channel's voxels: the object's class, mostly on its ground-truth voxels (model grid).
  const int factor = static_cast<int>(config.get_int("model3d.grid_factor"));
  const eval::PanopticVolume gt = eval::downsample_volume({s.distance, s.semantic3d, s.instance3d}, factor);
  for (int64_t k = 0; k < K; ++k) {
    const torch::Tensor mine = r.panoptic.volume.instance == k + 1;
    const int64_t n = mine.sum().item<int64_t>();
    ASSERT_GT(n, 10) << "instance " << k + 1;
    EXPECT_EQ(r.panoptic.instance_classes.at(static_cast<int32_t>(k + 1)), s.instances2d[static_cast<size_t>(k)].semantic);
    // (Evaluation keeps every instance of the room: the volume holds the stored ids.)
    const int32_t stored = s.instances2d[static_cast<size_t>(k)].stored_id;
    const int64_t on_object = (mine & (gt.instance == stored)).sum().item<int64_t>();
    EXPECT_GE(static_cast<double>(on_object) / static_cast<double>(n), 0.5) << "instance " << k + 1 << ", stored id " << stored;
  }
  reconstruct::EvaluationMethod oracle{reconstruct::Method::kBackprojection, true, true};
  const nlohmann::json q = reconstruct::summary_json(reconstruct::evaluate_on_dataset(rec, ds, {0}, oracle));
  EXPECT_GT(q["prq_things"].get<double>(), 20.0) << q.dump();
  std::cout << "oracle back-projection: " << q.dump() << "\n";
  // Shapes that do not fit the image are refused with one line.
  given.masks = torch::zeros({K, 10, 10}, torch::kBool);
  EXPECT_THROW(rec.run(s.color, s.intrinsics, false, 0, s.depth, reconstruct::Method::kBackprojection, given), InputError);
}
