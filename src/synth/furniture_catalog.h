// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "io/image.h"

namespace p3d::synth {

/// Parses Java .properties text (`key=value` or `key: value`, `#`/`!` comments, trailing `\`
/// continuation, `\uXXXX` escapes converted to UTF-8, `\t \n \\ \= \:` escapes).
/// Throws InputError naming `name` and the line on a malformed `\u` escape.
std::map<std::string, std::string> parse_properties(const std::string& text, const std::string& name);

/// One entry of a Sweet Home 3D furniture catalog (PluginFurnitureCatalog.properties).
struct CatalogEntry {
  std::string archive;   ///< path of the .sh3f archive
  int index = 0;         ///< the `#i` of the keys
  std::string id, name, category;
  std::string license;   ///< license#i, else the catalog's license (UTF-8)
  std::string creator;   ///< creator#i, else the catalog's provider
  std::string model;     ///< OBJ member inside the archive, without the leading '/'
  double width = 0, depth = 0, height = 0;  ///< metres (catalog cm / 100); x, z, y extents
  bool door_or_window = false;
  /// Row-major 3x3 applied to model points (p' = M p) before scaling; identity when absent.
  std::array<double, 9> model_rotation{1, 0, 0, 0, 1, 0, 0, 0, 1};
};

/// Entries of one catalog archive: a furniture library (.sh3f, PluginFurnitureCatalog.properties)
/// or Sweet Home 3D's jar (its default catalog, DefaultFurnitureCatalog.properties); entries
/// without name, model or sizes are skipped.
/// Throws InputError naming the archive and key on unreadable archives or malformed numbers.
std::vector<CatalogEntry> read_catalog(const std::string& archive_path);

/// One rule of the class mapping table (configs/furniture_classes.txt).
struct ClassRule {
  int32_t semantic = 0;  ///< thing class 1..9, or 0 = exclude
  std::string category;  ///< lower case; "*" = any
  std::string pattern;   ///< lower case glob on the name
  int line = 0;
};

/// Reads the mapping table: lines `<class> | <category> | <name glob>` (see the file's header),
/// blank lines and `#` comments skipped. Throws InputError naming the file and line.
std::vector<ClassRule> read_class_rules(const std::string& path);

/// Class of `entry` by the first matching rule (case-insensitive); 0 when excluded, unmatched,
/// or a door/window.
int32_t classify_entry(const std::vector<ClassRule>& rules, const CatalogEntry& entry);

/// Model split of a class member. As in 3D-Front, the train, val and test rooms draw from one
/// shared model library; the held-out models furnish only the extra unseen-model test rooms.
enum class ModelSplit : int { kShared = 0, kHeldOut = 1 };

/// A loaded furniture model in its local frame: metres, y up, scaled to the catalog's
/// width (x) x height (y) x depth (z), centred on x and z, standing on y = 0; front faces +z.
struct FurnitureMesh {
  struct Material {
    std::array<float, 3> albedo{0.8f, 0.8f, 0.8f};  ///< Kd (multiplied with the texture)
    std::shared_ptr<const io::Image8> texture;      ///< map_Kd, RGB, or null
  };
  std::vector<std::array<float, 3>> vertices;  ///< 3 per triangle, [3T, 3] float32
  std::vector<std::array<float, 2>> uvs;       ///< 3 per triangle (0,0 where the OBJ has none)
  std::vector<int32_t> material;               ///< [T] index into materials
  std::vector<Material> materials;
  size_t num_triangles() const { return material.size(); }
};

/// Loads entry.model from its archive: OBJ + MTL + PNG/JPEG textures, rotated by
/// model_rotation and scaled as described above. A missing MTL member or texture leaves the
/// default material / no texture (some catalog models name files their archive lacks).
/// Throws InputError naming archive and member on a missing or malformed OBJ.
FurnitureMesh load_furniture_mesh(const CatalogEntry& entry);

/// The classified catalogs with a per-class shared / held-out model split and a thread-safe cache
/// of loaded meshes.
class FurnitureLibrary {
 public:
  /// Reads the catalogs in the given order: a folder stands for its `*.sh3f` (sorted by file
  /// name), a file is one archive (.sh3f or sweethome3d.jar); classifies the entries with the
  /// rules at `rules_path`. Within each class, of the models sorted by id every 10th (position 7
  /// of each block of 10) is held out, and one (the last) when a class of 2..7 models would
  /// otherwise hold none. Throws InputError on a missing catalog or a folder without archives.
  FurnitureLibrary(const std::vector<std::string>& catalogs, const std::string& rules_path);
  const std::vector<CatalogEntry>& entries() const { return entries_; }
  int32_t semantic(size_t i) const { return semantic_[i]; }
  /// Indices of entries of class `semantic` (1..9) in `split`.
  const std::vector<size_t>& models(int32_t semantic, ModelSplit split) const;
  /// Number of models per class (index 0 = excluded entries, all in [0]), shared / held out.
  std::array<std::array<int, 2>, 10> counts() const;
  /// Loaded mesh of entry i (loaded once; safe from several threads).
  std::shared_ptr<const FurnitureMesh> mesh(size_t i) const;

 private:
  std::vector<CatalogEntry> entries_;
  std::vector<int32_t> semantic_;
  std::array<std::array<std::vector<size_t>, 2>, 10> by_class_;
  mutable std::mutex mutex_;
  mutable std::map<size_t, std::shared_ptr<const FurnitureMesh>> cache_;
};

}  // namespace p3d::synth
