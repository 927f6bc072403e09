// SPDX-License-Identifier: MIT
// panoptic3d reconstruct: the whole method on photos (a labelled mesh, the evaluable volume, the 2D
// results, a summary and a viewer per photo), or on a file list for `evaluate`.
#include <torch/torch.h>

#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>

#include "cli/commands.h"
#include "cli/options.h"
#include "cli/photo_outputs.h"
#include "core/atomic_file.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "core/resources.h"
#include "data/dataset.h"
#include "eval/prediction.h"
#include "geometry/panoptic_mesh.h"
#include "io/exr.h"
#include "io/image.h"
#include "io/npy.h"
#include "reconstruct/evaluate_dataset.h"
#include "reconstruct/model_file.h"
#include "reconstruct/reconstruct.h"
#include "viewer/viewer.h"

namespace p3d::cli {

namespace {

namespace fs = std::filesystem;

/// fx, fy, cx, cy from "fx,fy,cx,cy".
geometry::Intrinsics parse_intrinsics(const std::string& text) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    try {
      size_t used = 0;
      v.push_back(std::stod(item, &used));
      P3D_CHECK_INPUT(used == item.size(), "");
    } catch (const std::exception&) {
      throw InputError("--intrinsics: '" + text + "' is not fx,fy,cx,cy (numbers)");
    }
  }
  P3D_CHECK_INPUT(v.size() == 4 && v[0] > 0 && v[1] > 0, "--intrinsics: '", text,
                  "' must be four numbers fx,fy,cx,cy with positive focal lengths");
  return {v[0], v[1], v[2], v[3], 0, 0};
}

/// A 3x3 or 4x4 matrix from K.npy, or from K.json ({"fx", "fy", "cx", "cy"} or a nested matrix).
geometry::Intrinsics read_intrinsics_file(const std::string& path) {
  P3D_CHECK_INPUT(fs::is_regular_file(path), path, ": no such intrinsics file");
  std::vector<double> m;
  int64_t rows = 0;
  if (path.size() > 4 && path.substr(path.size() - 4) == ".npy") {
    const io::NdArray a = io::read_npy(path).cast(io::DType::kFloat64);
    P3D_CHECK_INPUT(a.shape.size() == 2 && a.shape[0] == a.shape[1] && (a.shape[0] == 3 || a.shape[0] == 4), path,
                    ": expected a 3x3 or 4x4 intrinsic matrix");
    rows = a.shape[0];
    m.assign(a.ptr<double>(), a.ptr<double>() + rows * rows);
  } else {
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(std::ifstream(path));
    } catch (const nlohmann::json::exception& e) {
      throw InputError(path + ": not JSON (" + e.what() + "); give a K.npy matrix or JSON {fx, fy, cx, cy} or a matrix");
    }
    if (j.is_object() && j.contains("fx")) {
      try {
        return {j.at("fx").get<double>(), j.at("fy").get<double>(), j.at("cx").get<double>(), j.at("cy").get<double>(), 0, 0};
      } catch (const nlohmann::json::exception& e) {
        throw InputError(path + ": fx, fy, cx, cy must be numbers (" + e.what() + ")");
      }
    }
    const nlohmann::json& mat = j.is_object() && j.contains("matrix") ? j["matrix"] : j;
    P3D_CHECK_INPUT(mat.is_array() && (mat.size() == 3 || mat.size() == 4), path,
                    ": expected {fx, fy, cx, cy}, a 3x3 / 4x4 matrix or {\"matrix\": ...}");
    rows = static_cast<int64_t>(mat.size());
    for (const auto& r : mat) {
      P3D_CHECK_INPUT(r.is_array() && static_cast<int64_t>(r.size()) == rows, path, ": matrix rows must have ", rows,
                      " numbers");
      for (const auto& x : r) {
        P3D_CHECK_INPUT(x.is_number(), path, ": matrix entries must be numbers");
        m.push_back(x.get<double>());
      }
    }
  }
  geometry::Mat4 k{};
  k[15] = 1;
  for (int64_t r = 0; r < 3; ++r)
    for (int64_t c = 0; c < 3; ++c) k[static_cast<size_t>(r * 4 + c)] = m[static_cast<size_t>(r * rows + c)];
  k[10] = 1;
  return geometry::Intrinsics::from_matrix(k, 1, 1, path);
}

/// Photos of a folder (PNG / JPEG, sorted) or the one given.
std::vector<std::string> list_photos(const std::string& input) {
  P3D_CHECK_INPUT(fs::exists(input), input, ": no such photo or folder");
  if (!fs::is_directory(input)) return {input};
  std::vector<std::string> photos;
  for (const auto& e : fs::directory_iterator(input)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
    if (e.is_regular_file() && (ext == ".png" || ext == ".jpg" || ext == ".jpeg")) photos.push_back(e.path().string());
  }
  std::sort(photos.begin(), photos.end());
  P3D_CHECK_INPUT(!photos.empty(), input, ": no PNG or JPEG photo in the folder");
  return photos;
}

/// The folder name of each photo's results: its file name without the extension, unless another
/// photo of the list has the same one (room.png and room.jpg): then with the extension after an
/// underscore (room_png, room_jpg), so that no photo's results replace another's.
std::vector<std::string> result_names(const std::vector<std::string>& photos) {
  std::map<std::string, int> stems;
  for (const auto& p : photos) ++stems[fs::path(p).stem().string()];
  std::vector<std::string> names;
  for (const auto& p : photos) {
    const fs::path path(p);
    std::string name = path.stem().string();
    if (stems[name] > 1) name += "_" + path.extension().string().substr(1);
    names.push_back(name);
  }
  return names;
}

/// Writes every result of one photo into `dir` (which must not exist yet).
void write_results(const std::string& dir, const std::string& final_dir, const std::string& photo,
                   const reconstruct::PhotoReconstructor::Result& result,
                   const nlohmann::json& camera_source, const Config& config, const std::string& model_path,
                   const std::string& precision, const std::vector<std::string>& settings) {
  const fs::path out(dir);
  fs::create_directories(out);
  const reconstruct::Reconstruction& r = result.reconstruction;
  const torch::Tensor& rgb = result.photo.rgb;
  const geometry::Intrinsics& k = result.photo.intrinsics;
  const reconstruct::PhotoCrop& crop = result.photo.crop;
  const auto& p2 = r.prediction2d;
  const torch::Tensor depth = p2.depth.contiguous();
  io::ImageF depth_img(static_cast<int>(depth.size(1)), static_cast<int>(depth.size(0)), 1);
  std::copy(depth.data_ptr<float>(), depth.data_ptr<float>() + depth.numel(), depth_img.data.begin());
  io::write_exr_depth((out / "depth.exr").string(), depth_img);
  io::write_png((out / "depth.png").string(), depth_preview(depth));
  const auto& det = p2.detections;
  const int64_t D = det.scores.size(0);
  const torch::Tensor ids = D > 0 ? instance_map(p2.masks, det.scores) : torch::zeros({rgb.size(0), rgb.size(1)}, torch::kLong);
  io::write_png((out / "overlay.png").string(), overlay(rgb, ids, det.boxes.contiguous()));
  io::Image8 input(static_cast<int>(rgb.size(1)), static_cast<int>(rgb.size(0)), 3);
  std::copy(rgb.data_ptr<uint8_t>(), rgb.data_ptr<uint8_t>() + rgb.numel(), input.data.begin());
  io::write_png((out / "input.png").string(), input);
  write_file_atomic((out / "camera.json").string(),
                    nlohmann::json{{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", k.width}, {"height", k.height}}
                            .dump(2) +
                        "\n");
  eval::write_prediction((out / "prediction.npz").string(), r.panoptic.volume);
  geometry::write_panoptic_meshes((out / "mesh").string(), r.mesh);

  // Objects: each kept instance with its 2D detection, voxel count and box (metres, camera space).
  nlohmann::json objects = nlohmann::json::array();
  for (const reconstruct::Object3d& obj : result.objects) {
    nlohmann::json o{{"id", obj.id}, {"class", obj.semantic_class}, {"name", obj.name}, {"voxels", obj.voxels}};
    if (obj.detection >= 0) {
      o["detection"] = obj.detection;
      o["score"] = obj.score;
      o["detected_class"] = obj.detected_class;
    }
    if (obj.has_box) {
      o["box_min"] = obj.box_min;
      o["box_max"] = obj.box_max;
    }
    objects.push_back(o);
  }
  nlohmann::json detections = nlohmann::json::array();
  for (int64_t d = 0; d < D; ++d)
    detections.push_back({{"class", det.labels[d].item<int64_t>()},
                          {"name", class_name(static_cast<int32_t>(det.labels[d].item<int64_t>()))},
                          {"score", det.scores[d].item<double>()},
                          {"channel", r.channels[static_cast<size_t>(d)]}});
  const nlohmann::json summary{{"photo", photo},
                               {"resized", result.photo.resized},
                               {"crop", {{"x0", crop.x0}, {"y0", crop.y0}, {"width", crop.width}, {"height", crop.height},
                                         {"cropped", crop.cropped}}},
                               {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", k.width}, {"height", k.height}}},
                               {"intrinsics_source", camera_source},
                               {"model", model_path},
                               {"config", config.json().value("name", "")},
                               {"settings", settings},
                               {"precision", precision},
                               {"grid", {{"dims", result.grid.grid_dims()}, {"voxel_size", result.grid.voxel_size()}}},
                               {"lifted_voxels", r.lifted_voxels},
                               {"triangles", r.mesh.faces.size()},
                               {"objects", objects},
                               {"detections", detections},
                               {"seconds", r.seconds}};
  write_file_atomic((out / "summary.json").string(), summary.dump(2) + "\n");
  // Titled by the result's name: `dir` is the temporary folder renamed into place afterwards.
  if (viewer::viewer_available())
    write_file_atomic((out / "viewer.html").string(), viewer::build_viewer_html(dir, fs::path(final_dir).filename().string()));
}

Command add_reconstruct(CLI::App& app) {
  auto* cmd = app.add_subcommand("reconstruct", "Panoptic 3D reconstruction of photos: labelled meshes, the evaluable volume, 2D results");
  struct Args {
    std::string input, intrinsics, intrinsics_file, model = resource_path("models/panoptic_cpu.pt"), out;
    std::string pred_root, list, data_root, precision, dataset;
    std::vector<std::string> settings;
    int threads = 0;
    bool ground_truth_depth = false, ground_truth_instances = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("input", args->input, "A photo (PNG/JPEG) or a folder of photos");
  cmd->add_option("--intrinsics", args->intrinsics, "fx,fy,cx,cy at the photo's size (default: from the photo's Exif 35 mm equivalent focal length, else the 3D-Front camera's vertical field of view); a photo wider than the model's view or of another aspect is cropped to it");
  cmd->add_option("--intrinsics-file", args->intrinsics_file, "K.npy (3x3 / 4x4) or K.json ({fx, fy, cx, cy} or a matrix)");
  cmd->add_option("--model", args->model, "Panoptic model file (2D + 3D weights; default: the shipped one)")->capture_default_str();
  cmd->add_option("--out", args->out, "Folder for the results: OUT/<photo name>/");
  cmd->add_option("--threads", args->threads, "LibTorch threads (0: LibTorch's default)");
  cmd->add_option("--precision", args->precision,
                  "3D stage's convolution products: float32 or bfloat16 (AVX512_BF16 CPUs; float32 elsewhere); default: the model's config (model3d.inference_precision, float32 when absent)");
  add_inference_settings_option(cmd, args->settings, "the model changed for this run");
  cmd->add_option("--pred-root", args->pred_root, "Instead of photos: write ROOT/<scene>/prediction_<image>.npz for --list");
  cmd->add_option("--list", args->list, "File list of --data-root (with --pred-root)");
  cmd->add_option("--data-root", args->data_root, "Dataset root (with --pred-root)");
  add_dataset_option(cmd, args->dataset, "the model config's data.dataset, else front3d; with --pred-root");
  cmd->add_flag("--ground-truth-depth", args->ground_truth_depth,
                "With --pred-root: lift each sample's own depth instead of the predicted one (the paper's upper bound)");
  cmd->add_flag("--ground-truth-instances", args->ground_truth_instances,
                "With --pred-root: lift each sample's own 2D instance masks instead of the detections (paper-tables' oracle rows)");
  return {cmd, [args]() {
    warn_if_reference_blas();
    if (args->threads > 0) at::set_num_threads(args->threads);
    const auto load_start = std::chrono::steady_clock::now();
    reconstruct::PanopticModel model = reconstruct::load_panoptic_model(args->model);
    reconstruct::apply_inference_settings(model, args->settings);
    reconstruct::PhotoReconstructor engine(std::move(model), args->precision, args->model);
    log_info("reconstruct: model " + args->model + " loaded in " +
             std::to_string(std::chrono::duration<double>(std::chrono::steady_clock::now() - load_start).count()).substr(0, 4) +
             " s; " + std::to_string(at::get_num_threads()) + " tensor threads");
    const Config& config = engine.config();
    reconstruct::Reconstructor& rec = engine.reconstructor();
    if (!args->pred_root.empty()) {
      P3D_CHECK_INPUT(!args->list.empty() && !args->data_root.empty(), "--pred-root needs --list and --data-root");
      // The samples as paper-tables reads them (every stored instance, in stored order), with
      // only the fields this run lifts.
      data::DatasetOptions o = reconstruct::evaluation_dataset_options(dataset_options(config, args->dataset));
      o.fields = data::kColor | (args->ground_truth_depth ? data::kDepth : 0u) |
                 (args->ground_truth_instances ? data::kAll2d : 0u);
      const data::Dataset ds(args->data_root, args->list, o);
      Progress bar("reconstruct", static_cast<int64_t>(ds.size()));
      for (size_t i = 0; i < ds.size(); ++i) {
        const auto s = ds.try_load(i);
        bar.advance();
        if (!s) continue;
        const auto r = reconstruct::run_on_sample(
            rec, *s, {reconstruct::Method::kModel3d, args->ground_truth_depth, args->ground_truth_instances}, i);
        eval::write_prediction(eval::prediction_path(args->pred_root, s->name), r.panoptic.volume);
      }
      bar.finish();
      std::cout << "reconstruct: " << ds.size() << " predictions -> " << args->pred_root << "\n";
      return 0;
    }

    P3D_CHECK_INPUT(!args->ground_truth_depth && !args->ground_truth_instances,
                    "--ground-truth-depth and --ground-truth-instances need --pred-root (a dataset's samples)");
    P3D_CHECK_INPUT(!args->input.empty() && !args->out.empty(), "reconstruct: give a photo or folder and --out");
    P3D_CHECK_INPUT(args->intrinsics.empty() || args->intrinsics_file.empty(), "give --intrinsics or --intrinsics-file, not both");
    std::optional<geometry::Intrinsics> given;
    if (!args->intrinsics.empty()) given = parse_intrinsics(args->intrinsics);
    if (!args->intrinsics_file.empty()) given = read_intrinsics_file(args->intrinsics_file);
    if (!given)
      log_info("reconstruct: no intrinsics given; each photo's from its Exif 35 mm equivalent focal length where it has one, "
               "else the 3D-Front camera (fx = fy = 277.13 at 320x240: its vertical field of view, square pixels)");
    const std::vector<std::string> photos = list_photos(args->input);
    {
      std::error_code ec;
      fs::create_directories(args->out, ec);
      P3D_CHECK_INPUT(fs::is_directory(args->out), "--out ", args->out,
                      fs::exists(args->out) ? ": not a folder" : ": cannot create the folder (" + ec.message() + ")");
    }
    Progress bar("reconstruct", static_cast<int64_t>(photos.size()));
    int failed = 0;
    const std::vector<std::string> names = result_names(photos);
    for (size_t i = 0; i < photos.size(); ++i) {
      const std::string& photo = photos[i];
      const std::string& name = names[i];
      bar.advance();
      const std::string dir = (fs::path(args->out) / name).string();
      const std::string tmp = dir + ".tmp." + std::to_string(::getpid());
      const auto photo_start = std::chrono::steady_clock::now();
      try {
        io::PhotoExif exif;
        const io::Image8 img = io::read_photo_rgb8(photo, &exif);
        if (exif.orientation != 1)
          log_info("reconstruct: " + photo + ": turned upright by its EXIF orientation " + std::to_string(exif.orientation) +
                   " (" + std::to_string(img.width) + "x" + std::to_string(img.height) + ")");
        // The camera: the one given, else the photo's own (Exif), else the model's (prepare_photo);
        // summary.json's intrinsics_source says which: {"from": "intrinsics" | "intrinsics_file" |
        // "exif" | "default"}.
        std::optional<geometry::Intrinsics> camera = given;
        nlohmann::json camera_source{{"from", given ? (args->intrinsics.empty() ? "intrinsics_file" : "intrinsics") : "default"}};
        if (!args->intrinsics_file.empty()) camera_source["file"] = args->intrinsics_file;
        if (!given && exif.focal_length_35mm) {
          camera = geometry::Intrinsics::from_35mm_equivalent(*exif.focal_length_35mm, img.width, img.height);
          camera_source = {{"from", "exif"}, {"focal_length_35mm", *exif.focal_length_35mm}};
          char line[160];
          std::snprintf(line, sizeof(line), ": Exif 35 mm equivalent focal length %g mm: fx = fy = %.2f at %dx%d",
                        *exif.focal_length_35mm, camera->fx, img.width, img.height);
          log_info("reconstruct: " + photo + line);
        }
        const auto result = engine.run(img, camera, photo);
        const auto& r = result.reconstruction;
        fs::remove_all(tmp);
        write_results(tmp, dir, photo, result, camera_source, config, args->model, engine.precision(), args->settings);
        fs::remove_all(dir);
        fs::rename(tmp, dir);
        rusage usage{};
        ::getrusage(RUSAGE_SELF, &usage);  // ru_maxrss: kilobytes on Linux
        char timing[96];
        std::snprintf(timing, sizeof(timing), " (%.2f s with the files, peak memory %.0f MB)",
                      std::chrono::duration<double>(std::chrono::steady_clock::now() - photo_start).count(),
                      usage.ru_maxrss / 1024.0);
        std::cout << "reconstruct: " << photo << ": " << r.panoptic.instance_classes.size() << " objects, "
                  << r.mesh.faces.size() << " triangles -> " << dir << timing << "\n";
      } catch (const InputError& e) {
        std::error_code ec;
        fs::remove_all(tmp, ec);
        const std::string what = e.what();
        std::cerr << "panoptic3d: error: " << printable_line((what.find(photo) == std::string::npos ? photo + ": " : "") + what)
                  << "\n";
        ++failed;
      } catch (const fs::filesystem_error& e) {  // writing its results failed (a full disk, permissions)
        std::error_code ec;
        fs::remove_all(tmp, ec);
        std::cerr << "panoptic3d: error: " << photo << ": cannot write its results (" << e.code().message() << ": "
                  << e.path1().string() << ")\n";
        ++failed;
      }
    }
    bar.finish();
    return failed == 0 ? 0 : 2;
  }};
}

// Next to reconstruct, which reads what it writes (and to keep LibTorch-including files few).
Command add_export_3d(CLI::App& app) {
  auto* cmd = app.add_subcommand("export-3d", "Write a panoptic model file (2D + 3D weights + config, float16 by default) from a 3D training checkpoint");
  struct Args {
    std::string checkpoint, out;
    std::vector<std::string> settings;
    bool float32 = false;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--checkpoint", args->checkpoint, "Training checkpoint (RUN_DIR/checkpoint.pt) or model file")->required();
  cmd->add_option("--out", args->out, "Model file to write (e.g. models/panoptic_cpu.pt)")->required();
  cmd->add_flag("--float32", args->float32, "Keep float32 weights (default: float16, half the size)");
  add_inference_settings_option(cmd, args->settings,
                                "the written model, kept in its config as its default (e.g. tuned on the validation list)");
  return {cmd, [args]() {
    reconstruct::PanopticModel m = reconstruct::load_panoptic_model(args->checkpoint);
    reconstruct::apply_inference_settings(m, args->settings);
    reconstruct::save_panoptic_model(m, args->out, args->float32 ? torch::kFloat : torch::kHalf);
    int64_t n2 = 0, n3 = 0;
    for (const auto& p : m.model2d->parameters()) n2 += p.numel();
    for (const auto& p : m.model3d->parameters()) n3 += p.numel();
    std::cout << "export-3d: " << n2 << " 2D + " << n3 << " 3D parameters (" << (args->float32 ? "float32" : "float16")
              << ")";
    const char* separator = ", ";
    for (const std::string& setting : args->settings) {
      std::cout << separator << setting;
      separator = " ";
    }
    std::cout << " -> " << args->out << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("reconstruct", add_reconstruct);
P3D_REGISTER_COMMAND("export-3d", add_export_3d);

}  // namespace p3d::cli
