// SPDX-License-Identifier: MIT
#include <algorithm>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>

#include "cli/commands.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "synth/furniture_room.h"

namespace p3d::cli {

namespace {

Command add_synth(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "synth", "Generate a synthetic indoor dataset from Sweet Home 3D furniture in the preprocessed 3D-Front format");
  struct Args {
    std::string out;
    int64_t rooms = 1;
    uint32_t seed = 1;
    int views = 10;
    int attempts = synth::SynthOptions().view_attempts;
    int threads = 1;
    std::string shard;
    std::vector<std::string> catalogs;
    std::string class_table;
    int sheet_views = 8;
    std::vector<std::string> sheet_lists{"train", "val", "test", "test_unseen_models"};
  };
  auto args = std::make_shared<Args>();
  synth::SynthOptions defaults;
  args->catalogs = defaults.catalogs;
  args->class_table = defaults.class_table;
  cmd->add_option("--out", args->out, "Dataset root to write (resumes what is there)")->required();
  cmd->add_option("--rooms", args->rooms, "Number of rooms of the whole dataset")->capture_default_str();
  cmd->add_option("--seed", args->seed, "Dataset seed")->capture_default_str();
  cmd->add_option("--views-per-room", args->views, "Camera positions tried per room")->capture_default_str();
  cmd->add_option("--view-attempts", args->attempts, "Camera poses drawn per view until one passes the view rules")
      ->capture_default_str();
  cmd->add_option("--threads", args->threads, "Worker threads (output does not depend on it)")->capture_default_str();
  cmd->add_option("--shard", args->shard, "I/N: generate the I-th of N room ranges (0-based)");
  cmd->add_option("--catalog", args->catalogs,
                  "Furniture catalogs, in this order: folders of .sh3f archives, .sh3f files, sweethome3d.jar")
      ->capture_default_str();
  cmd->add_option("--class-table", args->class_table, "Catalog-to-class mapping table")->capture_default_str();
  cmd->add_option("--contact-sheet-views", args->sheet_views, "Views on root/contact_sheet.png (0 = none)")
      ->capture_default_str();
  cmd->add_option("--contact-sheet-lists", args->sheet_lists,
                  "Splits shown on the contact sheet (train, val, test, test_unseen_models): its views shared "
                  "between them, spread evenly over each list")
      ->delimiter(',')
      ->check(CLI::IsMember({"train", "val", "test", "test_unseen_models"}))
      ->capture_default_str();
  return {cmd, [args]() {
    P3D_CHECK_INPUT(args->rooms >= 1, "synth: --rooms must be >= 1, got ", args->rooms);
    P3D_CHECK_INPUT(args->threads >= 1 && args->threads <= 256, "synth: --threads must be in 1..256, got ", args->threads);
    int64_t shard = 0, shards = 1;
    if (!args->shard.empty()) {
      const size_t slash = args->shard.find('/');
      bool ok = slash != std::string::npos;
      try {
        size_t u1 = 0, u2 = 0;
        if (ok) {
          shard = std::stoll(args->shard.substr(0, slash), &u1);
          shards = std::stoll(args->shard.substr(slash + 1), &u2);
          ok = u1 == slash && u2 == args->shard.size() - slash - 1;
        }
      } catch (const std::exception&) {
        ok = false;
      }
      P3D_CHECK_INPUT(ok && shards >= 1 && shard >= 0 && shard < shards, "synth: --shard must be I/N with 0 <= I < N, got '",
                      args->shard, "'");
    }
    synth::SynthOptions opt;
    opt.catalogs = args->catalogs;
    opt.class_table = args->class_table;
    opt.views_per_room = args->views;
    opt.view_attempts = args->attempts;
    opt.threads = args->threads;
    const synth::FurnitureLibrary library(opt.catalogs, opt.class_table);
    const auto counts = library.counts();
    std::ostringstream cs;
    for (int32_t c = 1; c <= 9; ++c)
      cs << " " << class_name(c) << "=" << counts[c][0] << "/" << counts[c][1];
    log_info(str_cat("synth: ", library.entries().size(), " catalog entries, ", counts[0][0],
                     " left out; models per class (shared/held out):", cs.str()));
    const int64_t begin = args->rooms * shard / shards, end = args->rooms * (shard + 1) / shards;
    const synth::SynthStats st = synth::generate_rooms(args->out, library, opt, args->seed, begin, end);
    const int64_t complete = synth::write_file_lists(args->out, opt, args->seed, args->rooms);
    int64_t rejected = 0;
    for (const auto& [why, n] : st.dropped) rejected += n;
    std::cout << "rooms " << begin << ".." << end - 1 << ": " << st.views_kept << " views kept, " << st.views_dropped
              << " dropped (no passing pose in " << opt.view_attempts << " attempts); " << rejected
              << " camera poses rejected:\n";
    for (const auto& [why, n] : st.dropped) std::cout << "  rejected " << n << ": " << why << "\n";
    int64_t pix = 0, vox = 0;
    for (int c = 1; c < 13; ++c) {
      pix += st.pixels[c];
      vox += st.voxels[c];
    }
    std::cout << "class      objects  pixels%  surface-voxels%\n";
    for (int32_t c = 1; c < 13; ++c)
      std::cout << std::left << std::setw(10) << class_name(c) << std::right << std::setw(8)
                << (is_thing_class(c) ? std::to_string(st.objects[c]) : "-") << std::setw(9) << std::fixed
                << std::setprecision(2) << (pix ? 100.0 * st.pixels[c] / pix : 0.0) << std::setw(17)
                << (vox ? 100.0 * st.voxels[c] / vox : 0.0) << "\n";
    std::cout << "file lists cover " << complete << " of " << args->rooms << " rooms";
    if (complete < args->rooms) std::cout << " (run the other shards, then once more without --shard to finish the lists)";
    std::cout << "\n";
    if (args->sheet_views > 0) {
      // sheet_views / lists per split (the first ones one more when it does not divide), each
      // split's views spread evenly over its list (lists are ordered by room).
      std::vector<std::string> names;
      const auto n_lists = static_cast<int>(args->sheet_lists.size());
      for (int l = 0; l < n_lists; ++l) {
        std::vector<std::string> list;
        std::ifstream in(args->out + "/" + args->sheet_lists[static_cast<size_t>(l)] + "_list_3d.txt");
        for (std::string line; std::getline(in, line);)
          if (!line.empty()) list.push_back(line);
        const int want = args->sheet_views / n_lists + (l < args->sheet_views % n_lists ? 1 : 0);
        const int take = std::min<int>(want, static_cast<int>(list.size()));
        for (int i = 0; i < take; ++i) names.push_back(list[static_cast<size_t>(i) * list.size() / static_cast<size_t>(take)]);
      }
      if (!names.empty()) {
        synth::write_contact_sheet(args->out, names, args->out + "/contact_sheet.png", static_cast<int>(names.size()));
        std::cout << "contact sheet: " << args->out << "/contact_sheet.png (";
        for (size_t i = 0; i < names.size(); ++i) std::cout << (i ? ", " : "") << names[i];
        std::cout << ")\n";
      }
    }
    return 0;
  }};
}

Command add_synth_merge(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "synth-merge", "Join the shard roots of one synth dataset (synth --shard I/N, e.g. on several machines) into one root");
  struct Args {
    std::string out;
    std::vector<std::string> shards;
    int64_t rooms = 1;
    uint32_t seed = 1;
    int views = 10;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("SHARD_ROOT", args->shards, "The --out folders of the shards")->required();
  cmd->add_option("--out", args->out, "Dataset root to merge into (created; rooms already there count)")->required();
  cmd->add_option("--rooms", args->rooms, "Number of rooms of the whole dataset (as given to synth)")->required();
  cmd->add_option("--seed", args->seed, "Dataset seed (as given to synth)")->capture_default_str();
  cmd->add_option("--views-per-room", args->views, "View slots per room (as given to synth)")->capture_default_str();
  return {cmd, [args]() {
    synth::SynthOptions opt;
    opt.views_per_room = args->views;
    const int64_t moved = synth::merge_shards(args->shards, args->out, opt, args->seed, args->rooms);
    std::cout << "synth-merge: " << moved << " rooms moved into " << args->out << "; file lists cover all " << args->rooms
              << " rooms\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("synth", add_synth);
P3D_REGISTER_COMMAND("synth-merge", add_synth_merge);

}  // namespace p3d::cli
