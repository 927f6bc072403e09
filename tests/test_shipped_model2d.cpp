// The shipped 2D model (models/model2d_cpu.pt) on the shipped furniture sample, a room of another
// seed than the training set: it loads as the `cpu` config in float32, predicts deterministically
// and reaches the accuracy measured when it was committed (README, "The shipped 2D model"), so a
// change to the reader, the normalisation or the network that breaks it does not pass unnoticed.
#include <gtest/gtest.h>
#include <torch/types.h>

#include <string>

#include "core/config.h"
#include "data/dataset.h"
#include "eval/metrics_2d.h"
#include "model2d/model2d.h"

using namespace p3d;

namespace {
const std::string kModel = std::string(P3D_SAMPLES_DIR) + "/../../models/model2d_cpu.pt";
const std::string kSample = std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
}  // namespace

TEST(ShippedModel2d, LoadsAndReachesItsMeasuredAccuracyOnTheSample) {
  nlohmann::json config_json;
  model2d::Model2d model = model2d::load_model2d(kModel, &config_json);
  // Trained with configs/cpu_weight_decay.json (the 2D ablation's winner): the cpu network, only
  // the optimiser differs, so the 3D stage of the cpu configs lifts it.
  EXPECT_EQ(config_json["name"], "cpu_weight_decay");
  EXPECT_EQ(config_json["model2d"], Config::load("cpu").json()["model2d"]);
  for (const auto& p : model->parameters()) ASSERT_EQ(p.scalar_type(), torch::kFloat);
  const Config config = Config::from_json(config_json, kModel);
  data::DatasetOptions options = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
  options.fields = data::kAll2d;
  const data::Dataset dataset(kSample, "train_list_3d.txt", options);
  ASSERT_EQ(dataset.size(), 1u);
  const nlohmann::json m = eval::evaluate_model_2d(*model, dataset, 0, /*progress=*/false);
  // Measured when committed (evaluate-2d on this sample): abs-rel 0.3125, δ1 0.3639, box AP50
  // 0.0416 (the previous model, trained on 300 rooms: 0.3703, 0.3124, 0.0416); the bounds leave
  // room for rounding on other CPUs only. An untrained network of this config gives abs-rel ~0.99
  // and no AP.
  EXPECT_LT(m["depth_abs_rel"].get<double>(), 0.32) << m.dump();
  EXPECT_GT(m["depth_delta1"].get<double>(), 0.355) << m.dump();
  EXPECT_GT(m["box_ap50"].get<double>(), 0.03) << m.dump();

  // Deterministic: the same image twice gives the same prediction.
  model->eval();
  const auto sample = dataset.load(0);
  const auto a = model->predict(sample.color.unsqueeze(0)).at(0);
  const auto b = model->predict(sample.color.unsqueeze(0)).at(0);
  EXPECT_TRUE(torch::equal(a.depth, b.depth));
  EXPECT_TRUE(torch::equal(a.detections.scores, b.detections.scores));
}

// The fine-tuning config at the stored 320x240 input builds a network the shipped weights fit
// (what `train --stage 2d --init models/model2d_cpu.pt` needs), and that network still gives the
// 160x120 depth and theta the 3D stage lifts.
TEST(ShippedModel2d, WeightsFitTheInput320FineTuneConfig) {
  const Config config = Config::load("cpu_input320_finetune");
  model2d::Model2d model(model2d::Model2dOptions::from_config(config));
  torch::serialize::InputArchive archive = model2d::open_model_archive(kModel);
  model2d::read_model_state(model, archive, kModel);
  model2d::Model2d shipped = model2d::load_model2d(kModel);
  for (const auto& p : shipped->named_parameters())
    EXPECT_TRUE(torch::equal(model->named_parameters()[p.key()], p.value())) << p.key();
  model->eval();
  torch::NoGradGuard no_grad;
  const auto out = model->predict(torch::rand({1, 3, 240, 320}));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].depth.sizes(), (std::vector<int64_t>{120, 160}));
  EXPECT_EQ(out[0].theta.sizes(), (std::vector<int64_t>{80, 120, 160}));
  EXPECT_TRUE(torch::isfinite(out[0].depth).all().item<bool>());
}
