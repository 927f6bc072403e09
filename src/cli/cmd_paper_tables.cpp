// SPDX-License-Identifier: MIT
// panoptic3d paper-tables: the paper's results table (PRQ / RSQ / RRQ, things and stuff) and its
// per-class appendix table on a file list, for the method, its baselines and the ground-truth-
// depth upper bound, from the shipped models.
#include <ATen/Parallel.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>

#include "cli/commands.h"
#include "cli/options.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/labels.h"
#include "core/resources.h"
#include "eval/metrics_2d.h"
#include "eval/report.h"
#include "io/zip.h"
#include "reconstruct/evaluate_dataset.h"
#include "reconstruct/model_file.h"

namespace p3d::cli {

namespace {

namespace fs = std::filesystem;

struct Row {
  std::string key, label, model;
  reconstruct::EvaluationMethod method;
  bool things_only = false;
};

std::string cell(const nlohmann::json& j, const char* key) {
  if (!j.contains(key)) return "-";
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f", j[key].get<double>());
  return buf;
}

// A model file's size and CRC-32, read once per path (several rows share one file).
struct ModelFingerprint {
  size_t bytes = 0;
  std::string crc32;
};
using ModelFingerprints = std::map<std::string, ModelFingerprint>;

// What a row's numbers depend on besides the program: the model file's bytes (size and CRC-32, not
// its path or time, so a copied file is the same model), the data, the list and the settings.
nlohmann::json row_inputs(const std::string& key, const std::string& model, const nlohmann::json& common,
                          ModelFingerprints& fingerprints) {
  auto it = fingerprints.find(model);
  if (it == fingerprints.end()) {
    const std::vector<uint8_t> bytes = read_file_bytes(model);
    char crc[16];
    std::snprintf(crc, sizeof(crc), "%08x", io::crc32_update(0, bytes.data(), bytes.size()));
    it = fingerprints.emplace(model, ModelFingerprint{bytes.size(), crc}).first;
  }
  nlohmann::json j = common;
  j["row"] = key;
  j["model_bytes"] = it->second.bytes;
  j["model_crc32"] = it->second.crc32;
  j["program"] = std::string("panoptic3d ") + P3D_VERSION;
  return j;
}

Command add_paper_tables(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "paper-tables",
      "The paper's results tables (PRQ/RSQ/RRQ, per class) for the model, its baselines and GT depth. Each row is "
      "kept in OUT/rows/<row>.json as it finishes; a rerun with the same inputs reuses those rows, so a stopped run "
      "goes on where it was");
  struct Args {
    std::string data_root, list = "test_list_3d.txt", model = resource_path("models/panoptic_cpu.pt");
    std::string model_ic, out, dataset;
    std::vector<std::string> settings;
    int64_t max_images = 0;
    int threads = 0;
    bool oracle_instances = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--data-root", args->data_root, "Dataset root")->required();
  cmd->add_option("--list", args->list, "File list (the test split)")->capture_default_str();
  add_dataset_option(cmd, args->dataset,
                     "the model config's data.dataset, else front3d; matterport: ceiling counted, at 6 cm or coarser");
  cmd->add_option("--model", args->model, "Panoptic model file of the method (default: the shipped one)")->capture_default_str();
  cmd->add_option("--model-ic", args->model_ic,
                  "Panoptic model trained with model3d.use_instances = false (the \"w/o instance propagation + IC\" row)");
  cmd->add_option("--out", args->out, "Folder for paper_tables.md and paper_tables.json")->required();
  cmd->add_option("--max-images", args->max_images, "Evaluate this many views spread evenly over the list (0: all)");
  cmd->add_option("--threads", args->threads, "LibTorch threads (0: LibTorch's default)");
  add_inference_settings_option(cmd, args->settings, "every row's model changed for this run (e.g. tuned on the validation list)");
  cmd->add_flag("--oracle-instances", args->oracle_instances,
                "Add two rows that lift the ground-truth 2D instance masks in place of the detections, with the "
                "predicted and with the ground-truth depth (upper bounds)");
  return {cmd, [args]() {
    warn_if_reference_blas();
    if (args->threads > 0) at::set_num_threads(args->threads);
    std::vector<Row> rows{
        {"backprojection", "back-projection (w/o 3D)", args->model, {reconstruct::Method::kBackprojection, false}, true},
        {"ic", "w/o instance propagation + IC", args->model_ic, {}, false},
        {"full", "full", args->model, {}, false},
        {"full_gt_depth", "full, ground-truth depth", args->model, {reconstruct::Method::kModel3d, true}, false},
    };
    // The two oracle rows split what the 2D stage costs the full model: its detections (the
    // predicted depth with the true instance masks) and its depth as well (both true).
    if (args->oracle_instances) {
      rows.push_back({"full_gt_instances", "full, ground-truth 2D instances", args->model,
                      {reconstruct::Method::kModel3d, false, true}, false});
      rows.push_back({"full_gt_depth_instances", "full, ground-truth depth and 2D instances", args->model,
                      {reconstruct::Method::kModel3d, true, true}, false});
    }
    nlohmann::json all;
    all["data_root"] = args->data_root;
    all["list"] = args->list;
    all["settings"] = args->settings;
    nlohmann::json common;
    common["data_root"] = fs::weakly_canonical(args->data_root).string();
    common["list"] = args->list;
    common["dataset"] = args->dataset;
    common["settings"] = args->settings;
    common["max_images"] = args->max_images;
    const fs::path rows_dir = fs::path(args->out) / "rows";
    make_directories(rows_dir.string());
    std::map<std::string, nlohmann::json> results;
    ModelFingerprints fingerprints;
    for (const Row& row : rows) {
      if (row.model.empty()) {
        std::cout << "paper-tables: " << row.label << ": no model given (--model-ic), row left empty\n";
        continue;
      }
      // A row a stopped run finished (hours on a full test list) is reused when nothing it
      // depends on changed; any difference computes it again.
      const nlohmann::json inputs = row_inputs(row.key, row.model, common, fingerprints);
      const std::string row_file = (rows_dir / (row.key + ".json")).string();
      if (fs::exists(row_file)) {
        nlohmann::json kept;
        try {
          kept = nlohmann::json::parse(std::ifstream(row_file));
        } catch (const nlohmann::json::exception&) {
          kept = nullptr;  // unreadable: computed again below and written over
        }
        if (kept.is_object() && kept.contains("inputs") && kept["inputs"] == inputs && kept.contains("result")) {
          std::cout << "paper-tables: " << row.label << ": reused " << row_file << "\n";
          results[row.key] = kept["result"];
          all["methods"][row.key] = kept["result"];
          continue;
        }
      }
      reconstruct::PanopticModel m = reconstruct::load_panoptic_model(row.model);
      reconstruct::apply_inference_settings(m, args->settings);
      const Config config = Config::from_json(m.config, row.model + ":config_json");
      if (row.key == "ic")
        P3D_CHECK_INPUT(!config.get_bool("model3d.use_instances"), row.model,
                        ": --model-ic must be trained with model3d.use_instances = false");
      reconstruct::Reconstructor rec(m.model2d, m.model3d, config);
      const data::DatasetOptions options = dataset_options(config, args->dataset);
      const data::Dataset ds(args->data_root, args->list, reconstruct::evaluation_dataset_options(options));
      P3D_CHECK_INPUT(ds.size() > 0, args->data_root, "/", args->list, ": no samples");
      const eval::PanopticAccumulator acc = reconstruct::evaluate_on_dataset(
          rec, ds, eval::evenly_spaced(ds.size(), args->max_images), row.method, "paper-tables " + row.key);
      nlohmann::json j = eval::results_json(acc);
      j.erase("per_image");
      j["label"] = row.label;
      j["model"] = row.model;
      j["things_only"] = row.things_only;
      j["voxel_size"] = config.get_double("grid.voxel_size") * reconstruct::evaluation_grid_factor(config, options.kind);
      if (row.things_only)  // the 2D stage predicts no stuff: as the paper, only things are scored
        for (const char* k : {"prq", "rsq", "rrq", "prq_stuff", "rsq_stuff", "rrq_stuff"}) j.erase(k);
      results[row.key] = j;
      all["methods"][row.key] = j;
      write_file_atomic(row_file, nlohmann::json{{"inputs", inputs}, {"result", j}}.dump(2) + "\n");
    }

    std::ostringstream md;
    md << "| method | PRQ | RSQ | RRQ | PRQ things | RSQ things | RRQ things | PRQ stuff | RSQ stuff | RRQ stuff |\n"
       << "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    for (const Row& row : rows) {
      md << "| " << row.label;
      const auto it = results.find(row.key);
      for (const char* k : {"prq", "rsq", "rrq", "prq_things", "rsq_things", "rrq_things", "prq_stuff", "rsq_stuff",
                            "rrq_stuff"})
        md << " | " << (it == results.end() ? std::string("n/a") : cell(it->second, k));
      md << " |\n";
    }
    // Not in the paper: the class-agnostic geometry of each row (eval::GeometryCounts).
    // Observed: the region the ground-truth depth shows (eval::observed_region); occluded: the
    // rest, which had to be completed.
    md << "\nGeometry (class-agnostic surface voxels within one voxel of the other side; not part of PRQ; observed ="
          " the visible surface and the free space in front of it, by the ground-truth depth; occluded = the rest)\n\n"
       << "| method | precision | recall | F1 | observed precision | observed recall | occluded precision | occluded recall "
          "| occluded F1 |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    for (const Row& row : rows) {
      const auto it = results.find(row.key);
      if (it == results.end()) continue;
      const nlohmann::json& g = it->second["geometry"];
      const nlohmann::json none = nlohmann::json::object();
      const nlohmann::json& ob = g.contains("observed") ? g["observed"] : none;
      const nlohmann::json& oc = g.contains("occluded") ? g["occluded"] : none;
      md << "| " << row.label << " | " << cell(g, "precision") << " | " << cell(g, "recall") << " | " << cell(g, "f1")
         << " | " << cell(ob, "precision") << " | " << cell(ob, "recall") << " | " << cell(oc, "precision") << " | "
         << cell(oc, "recall") << " | " << cell(oc, "f1") << " |\n";
    }
    // The appendix's per-class tables: one per quality, methods as rows, classes as columns.
    for (const char* q : {"prq", "rsq", "rrq"}) {
      std::string upper(q);
      for (char& c : upper) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      md << "\n" << upper << " per class\n\n| method";
      for (int32_t c = kFirstThingClass; c <= kCeiling; ++c) md << " | " << class_name(c);
      md << " |\n| ---";
      for (int32_t c = kFirstThingClass; c <= kCeiling; ++c) md << " | ---:";
      md << " |\n";
      for (const Row& row : rows) {
        const auto it = results.find(row.key);
        if (it == results.end()) continue;
        md << "| " << row.label;
        for (int32_t c = kFirstThingClass; c <= kCeiling; ++c) {
          const std::string id = std::to_string(c);
          const nlohmann::json& pc = it->second["per_class"];
          const bool scored = pc.contains(id) && !(row.things_only && is_stuff_class(c));
          md << " | " << (scored ? cell(pc[id], q) : std::string("-"));
        }
        md << " |\n";
      }
    }
    if (!results.empty()) {
      const nlohmann::json& any = results.begin()->second;
      md << "\n" << any["num_images"].get<int64_t>() << " views of " << args->data_root << "/" << args->list << ", "
         << any["voxel_size"].get<double>() * 100 << " cm voxels.\n";
    }
    write_file_atomic((fs::path(args->out) / "paper_tables.json").string(), all.dump(2) + "\n");
    write_file_atomic((fs::path(args->out) / "paper_tables.md").string(), md.str());
    std::cout << md.str();
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("paper-tables", add_paper_tables);

}  // namespace p3d::cli
