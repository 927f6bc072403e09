// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "io/mesh.h"

namespace p3d::io {

/// One Wavefront MTL material, as tinyobjloader reads it. The defaults below are those given to
/// materials named by `usemtl` but defined in no MTL file; an MTL material without `Kd` has
/// tinyobjloader's 0.
struct Material {
  std::string name;
  std::array<float, 3> ambient{0, 0, 0};           ///< Ka, RGB 0..1
  std::array<float, 3> diffuse{0.8f, 0.8f, 0.8f};  ///< Kd, RGB 0..1
  std::array<float, 3> specular{0, 0, 0};          ///< Ks, RGB 0..1
  float shininess = 0;                             ///< Ns
  float opacity = 1;                               ///< d, or 1 - Tr (whichever comes last)
  /// map_Kd file name (relative to the MTL file) with tinyobjloader's option parsing (-s/-o/-t
  /// take 3 numbers, -clamp/-blendu/... on|off); empty when the material has no diffuse texture.
  std::string diffuse_texture;
};

/// An OBJ model as written in the file, with 0-based indices and polygons fan-triangulated.
struct ObjModel {
  std::vector<std::array<float, 3>> positions;  ///< #P x 3 `v` (w and vertex colours dropped)
  std::vector<std::array<float, 2>> texcoords;  ///< #T x 2 `vt` (u, v; v = 0 when absent)
  std::vector<std::array<float, 3>> normals;    ///< #N x 3 `vn`
  struct Face {
    std::array<int32_t, 3> v;   ///< indices into positions
    std::array<int32_t, 3> vt;  ///< indices into texcoords, -1 = absent
    std::array<int32_t, 3> vn;  ///< indices into normals, -1 = absent
    int32_t material = -1;      ///< index into materials, -1 = none (before any usemtl)
  };
  std::vector<Face> faces;          ///< #F triangles
  std::vector<Material> materials;  ///< from mtllib files, in order, plus usemtl-only names
};

/// Parses OBJ text with tinyobjloader; `name` (a path or "<memory>") starts every error message,
/// with the line where one is known.
///
/// tinyobjloader reads `v x y z [w]` (vertex colours dropped), `vt u [v]`, `vn x y z`, `f` with
/// corners `v`, `v/vt`, `v//vn` or `v/vt/vn` (1-based, or negative = relative to the elements
/// read so far), `usemtl <name>` (the rest of the line) and `mtllib <file>`; everything else
/// (o, g, s, l, p, curves, unknown statements) is skipped, and a number it cannot read is 0.
/// On top of it: polygons are fan-triangulated as (0,i,i+1); faces with fewer than 3 corners
/// (edges some exporters write as `f a b`) make no triangle; `mtllib` calls `load_mtl(file)` and
/// parses the text with parse_mtl (with an empty `load_mtl`, mtllib lines are ignored; of a line
/// naming several files, tinyobjloader loads the first that loads); a `usemtl` name that no MTL
/// file defines creates a Material with that name and the defaults above, replaced by a later
/// definition; when two MTL files define a name, the first definition wins.
/// Throws InputError on an index 0 or one that is not a number, indices outside the arrays (with
/// the face's line), non-finite values (with their line), and errors thrown by `load_mtl`
/// (prefixed with the mtllib line and file).
ObjModel parse_obj(const std::string& text, const std::string& name,
                   const std::function<std::string(const std::string& mtl_file)>& load_mtl);

/// Parses MTL text with tinyobjloader: `newmtl` (the rest of the line), `Ka`, `Kd`, `Ks`, `Ns`,
/// `d` (wins over `Tr`), `Tr` (opacity = 1 - Tr), `map_Kd [options] file`; other statements and
/// those before the first `newmtl` are ignored. tinyobjloader reports no errors for MTL text
/// (what it cannot read is 0); `name` is kept for the callers' messages.
std::vector<Material> parse_mtl(const std::string& text, const std::string& name);

/// Reads the OBJ file at `path`; mtllib files are loaded relative to its folder. A missing MTL
/// file is an InputError naming the OBJ line and the MTL path.
ObjModel read_obj(const std::string& path);

/// Writes `model` to `obj_path` and its materials to `mtl_file_name` in the same folder (the OBJ
/// refers to it by `mtllib mtl_file_name`), each atomically. Floats are printed in their shortest
/// round-trip form, so parse_obj returns the same arrays. Texture paths are written as given.
/// OBJ cannot switch back to "no material", so faces with material -1 are written first; all
/// other faces keep their order. With an empty `mtl_file_name` no MTL file is written, which
/// requires every face to have material -1 and `model.materials` to be empty.
/// Throws InputError (naming `obj_path`) on indices out of range or unwritable material names.
void write_obj(const std::string& obj_path, const ObjModel& model,
               const std::string& mtl_file_name);

/// Converts to an indexed triangle Mesh. One Mesh vertex is made per distinct
/// (position, normal, material) triple used by the faces, so shared corners stay shared while
/// hard normal edges and material borders split vertices. Positions not used by any face are
/// dropped (a model without faces becomes a point cloud of all its positions); vertex order
/// follows first use. normals are filled when every face corner has a `vn`
/// (else left empty); colors are the material's Kd ×255 (rounded, clamped; faces without material
/// get the default Kd 0.8) when the model has any material (else empty). semantic and instance
/// stay empty. Throws InputError on indices out of range.
Mesh to_mesh(const ObjModel& model);

}  // namespace p3d::io
