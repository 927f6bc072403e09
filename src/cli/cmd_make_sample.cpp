// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "core/log.h"
#include "synth/box_scene.h"

namespace p3d::cli {

namespace {

Command add_make_sample(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "make-sample", "Write a small dataset of analytic box rooms in the preprocessed 3D-Front or Matterport format");
  struct Args {
    std::string out, dataset = "front3d";
    uint32_t seed = 1;
    int views = 1;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--out", args->out, "Dataset root to write")->required();
  cmd->add_option("--seed", args->seed, "Scene seed (the scene folder is boxroom-<seed>)")->capture_default_str();
  cmd->add_option("--views", args->views, "Number of views")->capture_default_str();
  cmd->add_option("--dataset", args->dataset,
                  "File format: front3d (PNG, EXR, flipped volumes) or matterport (JPEG, 16-bit depth PNG, "
                  "per-image intrinsics, signed distance with mask, volumes not flipped)")
      ->check(CLI::IsMember({"front3d", "matterport"}))
      ->capture_default_str();
  return {cmd, [args]() {
    const auto names =
        synth::write_box_sample(args->out, args->seed, args->views, data::parse_dataset_kind(args->dataset));
    for (const auto& n : names) std::cout << args->out << "/" << n << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("make-sample", add_make_sample);

}  // namespace p3d::cli
