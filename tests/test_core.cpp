// SPDX-License-Identifier: MIT
#include <gtest/gtest.h>

#include "test_util.h"
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "core/atomic_file.h"
#include "core/config.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"

using namespace p3d;
namespace fs = std::filesystem;

namespace {
std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "/p3d_core_" + std::to_string(::getpid()) + "_" + name;
}
}  // namespace

TEST(Error, PrintableLineEscapesBinaryBytesAndKeepsUtf8) {
  EXPECT_EQ(p3d::printable_line("a.png: bad\nsecond line"), "a.png: bad");
  EXPECT_EQ(p3d::printable_line("Wohnzimmer_\xc3\xa4.jpg \xe2\x82\xac \xf0\x9f\x98\x80"),
            "Wohnzimmer_\xc3\xa4.jpg \xe2\x82\xac \xf0\x9f\x98\x80");
  EXPECT_EQ(p3d::printable_line("last read: '\x89PNG\x1a'"), "last read: '\\x89PNG\\x1a'");
  EXPECT_EQ(p3d::printable_line("tab\there \x7f"), "tab\\x09here \\x7f");
  EXPECT_EQ(p3d::printable_line("cut \xc3"), "cut \\xc3");                // a sequence cut short
  EXPECT_EQ(p3d::printable_line("overlong \xc0\xaf"), "overlong \\xc0\\xaf");
  EXPECT_EQ(p3d::printable_line(""), "");
}

TEST(AtomicFile, ReplacesOnlyOnSuccessAndLeavesNoTemporary) {
  const std::string path = temp_path("atomic.txt");
  write_file_atomic(path, std::string("first"));
  EXPECT_EQ(p3d::test::file_text(path), "first");
  EXPECT_THROW(write_file_atomic(path,
                                 [](std::ostream& out) {
                                   out << "partial";
                                   throw InputError("disk on fire");
                                 }),
               InputError);
  EXPECT_EQ(p3d::test::file_text(path), "first");
  for (const auto& e : fs::directory_iterator(fs::path(path).parent_path()))
    EXPECT_EQ(e.path().string().find(path + ".tmp"), std::string::npos) << e.path();
  write_file_atomic(path, std::vector<uint8_t>{'o', 'k'});
  EXPECT_EQ(p3d::test::file_text(path), "ok");
  fs::remove(path);
  EXPECT_NE(p3d::test::input_error_of([&] { read_file_bytes(path); }).find(path + ": file not found"), std::string::npos);
  EXPECT_NE(p3d::test::input_error_of([&] { write_file_atomic("/nonexistent-dir/x.txt", std::string("x")); }).find("/nonexistent-dir/x.txt"),
            std::string::npos);
}

TEST(Config, ShippedConfigsLoadAndAgreeWithDesign) {
  for (const char* name : {"paper", "cpu"}) {
    const Config c = Config::load(name);
    EXPECT_EQ(c.get_string("name"), name);
    EXPECT_EQ(c.get_int_list("grid.dims", 3), (std::vector<int64_t>{256, 256, 256}));
    EXPECT_DOUBLE_EQ(c.get_double("grid.voxel_size"), 0.03);
    EXPECT_EQ(c.get_int_list("grid.index_offset", 3), (std::vector<int64_t>{0, 1, 1}));
    EXPECT_EQ(c.get_int("data.max_instances"), 15);
  }
}

// configs/cpu_ic.json is cpu with one key changed; a file may extend a path too, objects merge
// key by key and a cycle is an error naming the file.
TEST(Config, ExtendsMergesIntoTheBaseConfig) {
  const Config cpu = Config::load("cpu"), ic = Config::load("cpu_ic");
  EXPECT_EQ(ic.get_string("name"), "cpu_ic");
  EXPECT_FALSE(ic.get_bool("model3d.use_instances"));
  nlohmann::json expected = cpu.json();
  expected["name"] = "cpu_ic";
  expected["model3d"]["use_instances"] = false;
  EXPECT_EQ(ic.json(), expected);
  const std::string a = temp_path("a.json"), b = temp_path("b.json");
  std::ofstream(a) << "{\"extends\": \"" << b << "\", \"x\": {\"p\": 1}}";
  std::ofstream(b) << "{\"x\": {\"p\": 2, \"q\": 3}, \"y\": 4}";
  EXPECT_EQ(Config::load(a).json(), nlohmann::json::parse(R"({"x": {"p": 1, "q": 3}, "y": 4})"));
  std::ofstream(b) << "{\"extends\": \"" << a << "\"}";
  EXPECT_NE(p3d::test::input_error_of([&] { Config::load(a); }).find("chain deeper than 8 (a cycle?)"), std::string::npos);
  fs::remove(a);
  fs::remove(b);
}

// configs/cpu_5k.json (the previous shipped 3D model's schedule) differs from cpu only in the 3D training
// schedule, and cpu_5k_ic from it only as cpu_ic from cpu: same network, data and inference.
TEST(Config, TheShortScheduleChangesOnlyTheThreeDSchedule) {
  const Config cpu = Config::load("cpu"), short5k = Config::load("cpu_5k"), ic5k = Config::load("cpu_5k_ic");
  nlohmann::json expected = cpu.json();
  expected["name"] = "cpu_5k";
  expected["train3d"]["iterations"] = 5000;
  expected["train3d"]["lr_steps"] = {3750, 4500};
  expected["train3d"]["level_start"] = {0, 350, 650};
  EXPECT_EQ(short5k.json(), expected);
  expected["name"] = "cpu_5k_ic";
  expected["model3d"]["use_instances"] = false;
  EXPECT_EQ(ic5k.json(), expected);
}

// configs/cpu_adapt3d.json (the cpu 3D stage carried over to another 2D stage): cpu with 3000
// iterations more at a tenth, then a hundredth, of the learning rate; the network is cpu's, so
// `train --init` takes the shipped model's 3D stage into it.
TEST(Config, TheAdaptConfigContinuesTheThreeDScheduleOnly) {
  nlohmann::json expected = Config::load("cpu").json();
  expected["name"] = "cpu_adapt3d";
  expected["train3d"]["learning_rate"] = 5e-5;
  expected["train3d"]["iterations"] = 13000;
  expected["train3d"]["lr_steps"] = {12000};
  EXPECT_EQ(Config::load("cpu_adapt3d").json(), expected);
}

TEST(Config, TheFineTuneConfigsChangeOnlyTheTwoDScheduleAndInput) {
  nlohmann::json expected = Config::load("cpu_weight_decay").json();
  expected["name"] = "cpu_finetune";
  expected["train2d"]["learning_rate"] = 2e-5;
  expected["train2d"]["iterations"] = 4000;
  expected["train2d"]["lr_steps"] = {3000};
  expected["train2d"]["validate_every"] = 500;
  EXPECT_EQ(Config::load("cpu_finetune").json(), expected);
  expected["name"] = "cpu_input320_finetune";
  expected["model2d"]["input_size"] = {320, 240};
  expected["model2d"]["detection"]["anchor_sizes"] = {32, 64, 128, 256};
  EXPECT_EQ(Config::load("cpu_input320_finetune").json(), expected);
  expected = Config::load("cpu_finetune").json();
  expected["name"] = "cpu_mask28_finetune";
  expected["model2d"]["detection"]["mask_stage_stride"] = 1;
  EXPECT_EQ(Config::load("cpu_mask28_finetune").json(), expected);
}

// configs/cpu_continue2d.json (the shipped 2D model trained on at the cpu rate): cpu_weight_decay
// with an 8000-iteration schedule, steps at 5500 and 7000; nothing else changes (and the
// fine-mask and relative-depth variants add only mask_fine_layers / depth_relative_error, their
// sum both).
TEST(Config, TheContinueConfigChangesOnlyTheTwoDSchedule) {
  nlohmann::json expected = Config::load("cpu_weight_decay").json();
  expected["name"] = "cpu_continue2d";
  expected["train2d"]["iterations"] = 8000;
  expected["train2d"]["lr_steps"] = {5500, 7000};
  EXPECT_EQ(Config::load("cpu_continue2d").json(), expected);
  // cpu_continue2d_fine_masks: the same with the mask head's fine features of layers 1 and 2.
  expected["name"] = "cpu_continue2d_fine_masks";
  expected["model2d"]["detection"]["mask_fine_layers"] = {1, 2};
  EXPECT_EQ(Config::load("cpu_continue2d_fine_masks").json(), expected);
  // cpu_continue2d_rel_depth: the same schedule with the depth term on the relative error.
  expected = Config::load("cpu_continue2d").json();
  expected["name"] = "cpu_continue2d_rel_depth";
  expected["model2d"]["depth_relative_error"] = true;
  EXPECT_EQ(Config::load("cpu_continue2d_rel_depth").json(), expected);
  // cpu_continue2d_fine_masks_rel_depth: both changes together.
  expected["name"] = "cpu_continue2d_fine_masks_rel_depth";
  expected["model2d"]["detection"]["mask_fine_layers"] = {1, 2};
  EXPECT_EQ(Config::load("cpu_continue2d_fine_masks_rel_depth").json(), expected);
}

TEST(Config, ErrorsNameTheFileAndKey) {
  const std::string path = temp_path("config.json");
  {
    std::ofstream f(path);
    f << "// comment\n{\"grid\": {\"voxel_size\": \"big\", \"dims\": [1, 2]}}\n";
  }
  const Config c = Config::load(path);
  EXPECT_NE(p3d::test::input_error_of([&] { c.get_double("grid.voxel_size"); }).find(path + ": 'grid.voxel_size' must be a number"),
            std::string::npos);
  EXPECT_NE(p3d::test::input_error_of([&] { c.get_int("grid.nope"); }).find("missing key 'grid.nope'"), std::string::npos);
  EXPECT_NE(p3d::test::input_error_of([&] { c.get_int_list("grid.dims", 3); }).find("must have 3 entries, got 2"), std::string::npos);
  {
    std::ofstream f(path);
    f << "{\"grid\": ";
  }
  EXPECT_NE(p3d::test::input_error_of([&] { Config::load(path); }).find("invalid JSON"), std::string::npos);
  EXPECT_NE(p3d::test::input_error_of([&] { Config::load("no-such-config"); }).find("no-such-config: config not found"),
            std::string::npos);
  fs::remove(path);
}

TEST(Labels, ThingsStuffNamesAndPalette) {
  EXPECT_TRUE(is_thing_class(kCabinet));
  EXPECT_TRUE(is_thing_class(kOtherFurniture));
  EXPECT_FALSE(is_thing_class(kWall));
  EXPECT_FALSE(is_thing_class(kFreeSpace));
  EXPECT_TRUE(is_stuff_class(kCeiling));
  EXPECT_STREQ(class_name(kLamp), "lamp");
  EXPECT_STREQ(class_name(42), "unknown");
  EXPECT_EQ(class_color(kChair), (std::array<uint8_t, 3>{44, 160, 44}));
  EXPECT_EQ(class_color(-1), (std::array<uint8_t, 3>{255, 0, 255}));
  // Consecutive instance ids get clearly different colours.
  for (int id = 1; id < 30; ++id) {
    const auto a = instance_color(id), b = instance_color(id + 1);
    const int diff = std::abs(a[0] - b[0]) + std::abs(a[1] - b[1]) + std::abs(a[2] - b[2]);
    EXPECT_GT(diff, 60) << id;
  }
}

TEST(Log, DurationsAreHumanReadable) {
  EXPECT_EQ(format_duration(12.34), "12.3s");
  EXPECT_EQ(format_duration(185), "3m05s");
  EXPECT_EQ(format_duration(3720), "1h02m");
}

TEST(Progress, PlainLinesWhenNotATerminal) {
  // Captured stderr is a file, not a TTY: progress is a plain log line, printed once at the end.
  testing::internal::CaptureStderr();
  {
    Progress p("unit", 4, 1e9);
    for (int i = 0; i < 4; ++i) p.advance();
  }
  const std::string err = testing::internal::GetCapturedStderr();
  EXPECT_NE(err.find("unit: 4/4 (100%)"), std::string::npos) << err;
  EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
}
