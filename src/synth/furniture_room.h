// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/resources.h"
#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "synth/furniture_catalog.h"
#include "synth/mesh_scene.h"
#include "synth/path_tracer.h"

namespace p3d::synth {

/// How rooms look: materials of walls and floors, object tints, lights, exposure.
struct AppearanceOptions {
  double plain_wall_probability = 0.75;   ///< else coloured plaster
  double plain_floor_probability = 0.5;   ///< else planks or tiles
  double max_tint_saturation = 0.25;      ///< object tint: a pale colour...
  double min_tint_brightness = 0.75, max_tint_brightness = 1.15;  ///< ...times a brightness
  double lamp_on_probability = 0.7;       ///< a lamp's bulb is on
  double lamps_only_probability = 0.1;    ///< with a lamp on: no ceiling panel
  double panel_power = 3.0;               ///< radiance x area of a ceiling panel (x 0.6..1.4)
  double min_key = 0.34, max_key = 0.5;   ///< exposure: mean luminance before the tone curve
};

/// Parameters of the furniture-room generator (`panoptic3d synth`). Sizes in metres, angles in
/// radians.
struct SynthOptions {
  /// Furniture catalogs (see FurnitureLibrary): the sweethome3d-furniture libraries and the
  /// default catalog inside the sweethome3d package's jar.
  std::vector<std::string> catalogs = {"/usr/share/sweethome3d/furniture", "/usr/share/sweethome3d/sweethome3d.jar"};
  std::string class_table = resource_path("configs/furniture_classes.txt");
  int views_per_room = 10;        ///< view slots per room (paper: 10 camera positions)
  /// Camera poses drawn per view slot until one passes the view rules (1 = the paper's rule: a
  /// failing position is dropped). More attempts keep most slots: ~37% of single draws pass.
  int view_attempts = 6;
  int min_objects = 3, max_objects = 15;
  double min_room_size = 2.5, max_room_size = 8.0;    ///< width/depth of the bounding rectangle
  double min_room_height = 2.5, max_room_height = 3.2;
  double l_shape_probability = 0.35;
  double camera_height = 0.75;  ///< above the floor; positions inside or under objects are re-drawn (20 tries)
  double min_pitch = -0.05, max_pitch = 0.25;          ///< positive = looking down
  double central_region = 0.5;  ///< an object must appear in the central fraction of the image
  double min_object_depth = 1.0, max_object_depth = 7.0;
  int min_object_pixels = 200;
  double max_near_fraction = 0.02;
  double val_fraction = 0.1, test_fraction = 0.1;  ///< of the rooms that use the shared models
  /// Extra rooms furnished only with held-out models (test_unseen_models_list_3d.txt), as a
  /// fraction of all rooms; the other rooms split train/val/test by the fractions above.
  double unseen_models_fraction = 0.1;
  geometry::Intrinsics intrinsics = geometry::Intrinsics::front3d();
  geometry::FrustumGridOptions grid;  ///< its intrinsics are set from `intrinsics` at 160x120
  VolumeOptions volumes;
  AppearanceOptions appearance;
  PathTraceOptions render;  ///< RGB of kept views (its threads come from `threads`)
  int threads = 1;
  /// zlib level of the three 256^3 volume files (geometry, segmentation, weighting): writing
  /// them at the default level 6 costs ~3 CPU-s per view, at level 1 ~1.3 s (files 4.8 -> 5.9 MB).
  int volume_deflate_level = 1;
};

/// A placed furniture model: footprint centre (x, z), yaw about +y (the model's +z front turns to
/// (sin yaw, cos yaw)), elevation, catalog size.
struct PlacedObject {
  size_t entry = 0;
  int32_t semantic = 0;
  uint32_t instance = 0;
  double x = 0, z = 0, yaw = 0, elevation = 0;
  double width = 0, depth = 0, height = 0;
};

/// A generated room: floor polygon (counter-clockwise, y = 0), height, objects and the
/// triangle scene (walls 10, floor 11, ceiling 12, objects with their instance ids 1..K).
struct FurnitureRoom {
  std::vector<std::array<double, 2>> polygon;  ///< (x, z) corners
  std::vector<std::array<double, 4>> cells;    ///< axis-aligned rectangles (x0, z0, x1, z1) whose union is the floor
  double height = 2.8;
  std::vector<PlacedObject> objects;
  TriangleScene scene;
  std::vector<AreaLight> lights;  ///< of the path tracer (not geometry)
  float exposure_key = 0.34f;     ///< PathTraceOptions::key of this room's views
  bool contains(double x, double z) const;
};

/// Generates room `room` of the dataset with seed `seed`: all random choices come from
/// (seed, room), models from `models`' set of `library`. With `with_meshes` false only
/// the layout is made (room.scene then holds walls, floor and ceiling only).
FurnitureRoom generate_room(const FurnitureLibrary& library, const SynthOptions& options, uint32_t seed,
                            int64_t room, ModelSplit models, bool with_meshes = true);

/// Why a view was dropped (or kept).
enum class ViewVerdict { kKept, kCameraInObject, kNoCentralObject, kNoObjectInRange, kSmallObject, kTooClose };
const char* view_verdict_name(ViewVerdict v);

/// Applies the paper's view rules to a rendered view (segmap/depth as rendered): an object
/// pixel in the central region, an object pixel at depth within [min, max]_object_depth, every
/// visible object >= min_object_pixels. One rule of our own comes first: views where more than
/// max_near_fraction of the pixels lie nearer than the frustum (grid.depth_min) are dropped
/// (a camera facing a cabinet from 15 cm; their depth cannot be lifted into the grid).
ViewVerdict judge_view(const BoxView& view, const SynthOptions& options);

/// Split of a room. Train, val and test rooms are furnished from the shared models (the paper's
/// split: unseen rooms, seen furniture); unseen-model rooms only from the held-out ones.
enum class RoomSplit : int { kTrain = 0, kVal = 1, kTest = 2, kUnseenModels = 3 };
/// "train", "val", "test", "test_unseen_models": the file list `<name>_list_3d.txt`.
const char* room_split_name(RoomSplit split);
/// The models a room of `split` is furnished from.
ModelSplit room_models(RoomSplit split);
/// Split of room `room` (a function of seed and room only): unseen-model room with probability
/// unseen_models_fraction, else test / val / train by test_fraction / val_fraction.
RoomSplit room_split(uint32_t seed, int64_t room, const SynthOptions& options);

/// Per-run statistics.
struct SynthStats {
  int64_t rooms = 0, views_kept = 0;
  int64_t views_dropped = 0;                  ///< view slots where no attempt passed
  std::map<std::string, int64_t> dropped;     ///< rejected camera attempts by verdict name
  std::array<int64_t, 13> pixels{};           ///< per class, kept views
  std::array<int64_t, 13> voxels{};           ///< per class, surface voxels of kept views
  std::array<int64_t, 13> objects{};          ///< per thing class, placed objects in rooms
};

/// Scene folder name of room `room` ("synth-<seed>-<room, 5 digits>").
std::string room_folder(uint32_t seed, int64_t room);

/// Generates rooms [room_begin, room_end) into `root` in the preprocessed 3D-Front format.
/// A view whose `view_XXXX.json` exists is skipped (resume); that file is written last, after
/// the view's data files (or alone for a dropped view). Writes root/frustum_mask.npz. Returns
/// the statistics of the rooms in the range (resumed views included).
SynthStats generate_rooms(const std::string& root, const FurnitureLibrary& library, const SynthOptions& options,
                          uint32_t seed, int64_t room_begin, int64_t room_end);

/// Writes train/val/test/test_unseen_models_list_3d.txt from the view_XXXX.json files of rooms
/// [0, rooms); returns
/// the number of rooms that are complete (all views judged).
int64_t write_file_lists(const std::string& root, const SynthOptions& options, uint32_t seed, int64_t rooms);

/// Shards of one dataset (`synth --shard I/N` run in separate roots, e.g. on other machines)
/// joined into `root`: every room of [0, rooms) must be in exactly one of `shards` or already
/// in `root`, with a view_XXXX.json for each of options.views_per_room slots, and every
/// frustum_mask.npz byte-identical (one grid); a folder synth-<seed>-* outside the range is
/// refused. All of it is checked before anything moves (InputError naming the room, view or file
/// otherwise); then the room folders are moved into `root` (renamed; copied and removed across
/// file systems) and the file lists rebuilt. Returns the number of rooms moved.
int64_t merge_shards(const std::vector<std::string>& shards, const std::string& root, const SynthOptions& options,
                     uint32_t seed, int64_t rooms);

/// A contact sheet of up to `max_views` kept views, one row each: RGB | depth | semantics |
/// instances, read back from the files of `names` ("scene/image").
void write_contact_sheet(const std::string& root, const std::vector<std::string>& names, const std::string& path,
                         int max_views);

}  // namespace p3d::synth
