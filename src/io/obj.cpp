// SPDX-License-Identifier: MIT
#include "io/obj.h"

#include <tiny_obj_loader.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <map>
#include <sstream>
#include <string_view>
#include <unordered_map>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::io {
namespace {

bool is_blank(char c) { return c == ' ' || c == '\t' || c == '\v' || c == '\f' || c == '\r'; }

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_blank(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_blank(s.back())) s.remove_suffix(1);
  return s;
}

// 1-based line of the `k`-th (0-based) line whose trimmed text satisfies `match`; 0 when there
// is none. Only used to name the line of an error found after parsing (tinyobjloader's
// callbacks do not say which line they come from).
template <class Match>
int find_line(const std::string& text, size_t k, const Match& match) {
  size_t pos = 0;
  int line = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    ++line;
    const std::string_view body = trim(std::string_view(text).substr(pos, end - pos));
    pos = end + 1;
    if (match(body) && k-- == 0) return line;
  }
  return 0;
}

// Whether the trimmed line `body` is a `keyword` statement.
bool is_statement(std::string_view body, std::string_view keyword) {
  return body.size() > keyword.size() && body.substr(0, keyword.size()) == keyword &&
         is_blank(body[keyword.size()]);
}

// Line of the `k`-th statement `keyword`; for `f`, of the k-th face with 3 or more corners (the
// faces tinyobjloader hands over).
int line_of_statement(const std::string& text, std::string_view keyword, size_t k) {
  return find_line(text, k, [&](std::string_view body) {
    if (!is_statement(body, keyword)) return false;
    if (keyword != "f") return true;
    int corners = 0;
    bool in_token = false;
    for (char c : body.substr(1)) {
      if (is_blank(c)) {
        in_token = false;
      } else if (!in_token) {
        in_token = true;
        ++corners;
      }
    }
    return corners >= 3;
  });
}

Material from_tinyobj(const tinyobj::material_t& m) {
  Material out;
  out.name = m.name;
  for (int c = 0; c < 3; ++c) {
    out.ambient[c] = m.ambient[c];
    out.diffuse[c] = m.diffuse[c];
    out.specular[c] = m.specular[c];
  }
  out.shininess = m.shininess;
  out.opacity = m.dissolve;
  out.diffuse_texture = m.diffuse_texname;
  return out;
}

std::vector<Material> load_mtl_text(const std::string& text) {
  std::map<std::string, int> names;
  std::vector<tinyobj::material_t> parsed;
  std::istringstream in(text);
  std::string warn, err;
  tinyobj::LoadMtl(&names, &parsed, &in, &warn, &err);
  std::vector<Material> out;
  // tinyobjloader also returns the unnamed material it starts with when nothing precedes the
  // first newmtl (or the text is empty): not a material of the file.
  for (const tinyobj::material_t& m : parsed)
    if (!m.name.empty()) out.push_back(from_tinyobj(m));
  return out;
}

// What tinyobjloader's callbacks build: the model, with the OBJ's own index rules applied.
struct ObjBuilder {
  ObjModel model;
  std::unordered_map<std::string, int32_t> material_index;
  std::vector<bool> placeholder;  // created by usemtl, not (yet) defined by an MTL file
  int32_t current_material = -1;
  size_t face_statements = 0;  // faces with 3+ corners seen, for line_of_statement
  std::vector<size_t> face_of_triangle;  // the face statement of each triangle
  // The first problem met inside a callback (tinyobjloader cannot be stopped from one):
  // which statement (keyword, index among its kind) and what.
  std::string error;
  std::string error_keyword;
  size_t error_statement = 0;

  void fail(std::string_view keyword, size_t statement, std::string what) {
    if (!error.empty()) return;
    error = std::move(what);
    error_keyword = std::string(keyword);
    error_statement = statement;
  }

  void add_materials(const std::vector<Material>& mats) {
    for (const Material& m : mats) {
      const auto it = material_index.find(m.name);
      if (it == material_index.end()) {
        material_index.emplace(m.name, static_cast<int32_t>(model.materials.size()));
        model.materials.push_back(m);
        placeholder.push_back(false);
      } else if (placeholder[static_cast<size_t>(it->second)]) {
        model.materials[static_cast<size_t>(it->second)] = m;
        placeholder[static_cast<size_t>(it->second)] = false;
      }
    }
  }

  // A raw OBJ index (1-based, negative = relative, 0 = absent for vt/vn) against `count`
  // elements so far. Positive indices may point further down the file (checked at the end).
  bool resolve(int raw, size_t count, const char* what, size_t face, int32_t* out) {
    if (raw > 0) {
      *out = raw - 1;
      return true;
    }
    const int64_t resolved = static_cast<int64_t>(count) + raw;
    if (resolved < 0) {
      fail("f", face, str_cat(what, " index ", raw, " out of range (", count, " defined so far)"));
      return false;
    }
    *out = static_cast<int32_t>(resolved);
    return true;
  }

  static ObjBuilder& of(void* user) { return *static_cast<ObjBuilder*>(user); }

  static void vertex(void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t z, tinyobj::real_t) {
    ObjBuilder& b = of(user);
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z))
      b.fail("v", b.model.positions.size(), "non-finite vertex position");
    b.model.positions.push_back({x, y, z});
  }
  static void normal(void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t z) {
    ObjBuilder& b = of(user);
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z))
      b.fail("vn", b.model.normals.size(), "non-finite normal");
    b.model.normals.push_back({x, y, z});
  }
  static void texcoord(void* user, tinyobj::real_t u, tinyobj::real_t v, tinyobj::real_t) {
    ObjBuilder& b = of(user);
    if (!std::isfinite(u) || !std::isfinite(v)) b.fail("vt", b.model.texcoords.size(), "non-finite texture coordinate");
    b.model.texcoords.push_back({u, v});
  }
  static void face(void* user, tinyobj::index_t* corners, int n) {
    ObjBuilder& b = of(user);
    // Faces with fewer than 3 corners (exporters emit 2-corner "faces" for edges) make no
    // triangle; polygons are fanned as (0, i, i + 1).
    if (n < 3) return;
    const size_t statement = b.face_statements++;
    std::vector<std::array<int32_t, 3>> resolved(static_cast<size_t>(n));
    for (int i = 0; i < n; ++i) {
      const tinyobj::index_t& c = corners[i];
      std::array<int32_t, 3>& r = resolved[static_cast<size_t>(i)];
      r = {-1, -1, -1};
      if (c.vertex_index == 0) return b.fail("f", statement, "vertex index 0 or not a number (OBJ indices start at 1)");
      if (!b.resolve(c.vertex_index, b.model.positions.size(), "vertex", statement, &r[0])) return;
      if (c.texcoord_index != 0 && !b.resolve(c.texcoord_index, b.model.texcoords.size(), "texcoord", statement, &r[1])) return;
      if (c.normal_index != 0 && !b.resolve(c.normal_index, b.model.normals.size(), "normal", statement, &r[2])) return;
    }
    for (int i = 1; i + 1 < n; ++i) {
      ObjModel::Face f;
      const int tri[3] = {0, i, i + 1};
      for (int k = 0; k < 3; ++k) {
        const auto& r = resolved[static_cast<size_t>(tri[k])];
        f.v[k] = r[0];
        f.vt[k] = r[1];
        f.vn[k] = r[2];
      }
      f.material = b.current_material;
      b.model.faces.push_back(f);
      b.face_of_triangle.push_back(statement);
    }
  }
  static void usemtl(void* user, const char* name, int) {
    ObjBuilder& b = of(user);
    const std::string mat(trim(name));
    const auto it = b.material_index.find(mat);
    if (it != b.material_index.end()) {
      b.current_material = it->second;
      return;
    }
    // A name no MTL file defines (yet): a material with the defaults, under that name.
    b.current_material = static_cast<int32_t>(b.model.materials.size());
    b.material_index.emplace(mat, b.current_material);
    Material m;
    m.name = mat;
    b.model.materials.push_back(std::move(m));
    b.placeholder.push_back(true);
  }
};

// Hands the mtllib files to the caller's loader and parses them with tinyobjloader.
class MtlLoader final : public tinyobj::MaterialReader {
 public:
  MtlLoader(const std::function<std::string(const std::string&)>& load, ObjBuilder& builder)
      : load_(load), builder_(builder) {}
  bool operator()(const std::string& file, std::vector<tinyobj::material_t>*,
                  std::map<std::string, int>*, std::string*, std::string*) override {
    std::string text;
    try {
      text = load_(file);
    } catch (const InputError& e) {
      if (error_.empty()) {
        error_ = e.what();
        file_ = file;
      }
      return false;
    }
    builder_.add_materials(load_mtl_text(text));
    return true;
  }
  const std::string& error() const { return error_; }
  const std::string& file() const { return file_; }

 private:
  const std::function<std::string(const std::string&)>& load_;
  ObjBuilder& builder_;
  std::string error_, file_;  // the first loader error and its file
};

void put_float(std::string* out, float f) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof(buf), f);  // shortest round-trip form
  out->append(buf, r.ptr);
}

/// Checks every index of `model`; `what` starts the message.
void check_model(const ObjModel& model, const std::string& what) {
  auto in = [](int32_t i, size_t n) { return i >= 0 && static_cast<size_t>(i) < n; };
  for (size_t f = 0; f < model.faces.size(); ++f) {
    const ObjModel::Face& face = model.faces[f];
    for (int k = 0; k < 3; ++k) {
      P3D_CHECK_INPUT(in(face.v[k], model.positions.size()), what, ": face ", f,
                      ": position index ", face.v[k], " out of range [0, ", model.positions.size(),
                      ")");
      P3D_CHECK_INPUT(face.vt[k] == -1 || in(face.vt[k], model.texcoords.size()), what, ": face ",
                      f, ": texcoord index ", face.vt[k], " out of range [0, ",
                      model.texcoords.size(), ")");
      P3D_CHECK_INPUT(face.vn[k] == -1 || in(face.vn[k], model.normals.size()), what, ": face ", f,
                      ": normal index ", face.vn[k], " out of range [0, ", model.normals.size(),
                      ")");
    }
    P3D_CHECK_INPUT(face.material == -1 || in(face.material, model.materials.size()), what,
                    ": face ", f, ": material index ", face.material, " out of range [0, ",
                    model.materials.size(), ")");
  }
}

bool writable_name(const std::string& s) {
  if (s.empty() || s != trim(s)) return false;
  return s.find_first_of("\n\r#\\") == std::string::npos;
}

}  // namespace

std::vector<Material> parse_mtl(const std::string& text, const std::string& name) {
  (void)name;  // tinyobjloader reports nothing about MTL text that would need it
  return load_mtl_text(text);
}

ObjModel parse_obj(const std::string& text, const std::string& name,
                   const std::function<std::string(const std::string& mtl_file)>& load_mtl) {
  ObjBuilder builder;
  tinyobj::callback_t callbacks;
  callbacks.vertex_cb = &ObjBuilder::vertex;
  callbacks.normal_cb = &ObjBuilder::normal;
  callbacks.texcoord_cb = &ObjBuilder::texcoord;
  callbacks.index_cb = &ObjBuilder::face;
  callbacks.usemtl_cb = &ObjBuilder::usemtl;
  MtlLoader mtl_loader(load_mtl, builder);
  std::istringstream in(text);
  std::string warn, err;
  const bool ok = tinyobj::LoadObjWithCallback(in, callbacks, &builder, load_mtl ? &mtl_loader : nullptr,
                                               &warn, &err);
  if (!mtl_loader.error().empty()) {
    const int line = find_line(text, 0, [&](std::string_view body) {
      return is_statement(body, "mtllib") && body.find(mtl_loader.file()) != std::string_view::npos;
    });
    throw InputError(str_cat(name, ":", line, ": mtllib '", mtl_loader.file(), "': ", mtl_loader.error()));
  }
  if (!ok) throw InputError(str_cat(name, ": ", trim(err.substr(0, err.find('\n')))));
  if (!builder.error.empty()) {
    const int line = line_of_statement(text, builder.error_keyword, builder.error_statement);
    throw InputError(line > 0 ? str_cat(name, ":", line, ": ", builder.error)
                              : str_cat(name, ": ", builder.error));
  }
  ObjModel& model = builder.model;
  auto check = [&](int32_t i, size_t n, const char* what, size_t triangle) {
    if (i < 0 || static_cast<size_t>(i) < n) return;
    const int line = line_of_statement(text, "f", builder.face_of_triangle[triangle]);
    throw InputError(str_cat(name, ":", line, ": ", what, " index ", int64_t{i} + 1,
                             " out of range (the file defines ", n, ")"));
  };
  for (size_t f = 0; f < model.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) {
      check(model.faces[f].v[k], model.positions.size(), "vertex", f);
      check(model.faces[f].vt[k], model.texcoords.size(), "texcoord", f);
      check(model.faces[f].vn[k], model.normals.size(), "normal", f);
    }
  }
  return std::move(builder.model);
}

ObjModel read_obj(const std::string& path) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  const std::string text(bytes.begin(), bytes.end());
  const std::filesystem::path folder = std::filesystem::path(path).parent_path();
  return parse_obj(text, path, [&](const std::string& mtl_file) {
    const std::vector<uint8_t> mtl = read_file_bytes((folder / mtl_file).string());
    return std::string(mtl.begin(), mtl.end());
  });
}

void write_obj(const std::string& obj_path, const ObjModel& model,
               const std::string& mtl_file_name) {
  check_model(model, obj_path);
  if (mtl_file_name.empty()) {
    P3D_CHECK_INPUT(model.materials.empty(), obj_path,
                    ": model has materials but no MTL file name was given");
  } else {
    P3D_CHECK_INPUT(mtl_file_name.find_first_of(" \t\n\r#\\") == std::string::npos, obj_path,
                    ": MTL file name '", mtl_file_name,
                    "' must not contain blanks, '#' or backslashes");
  }
  for (size_t i = 0; i < model.materials.size(); ++i) {
    const Material& m = model.materials[i];
    P3D_CHECK_INPUT(writable_name(m.name), obj_path, ": material ", i, " name '", m.name,
                    "' is empty, has surrounding blanks or contains a newline, '#' or '\\'");
    for (size_t j = 0; j < i; ++j) {
      P3D_CHECK_INPUT(model.materials[j].name != m.name, obj_path, ": duplicate material name '",
                      m.name, "'");
    }
    P3D_CHECK_INPUT(m.diffuse_texture.empty() ||
                        (writable_name(m.diffuse_texture) && m.diffuse_texture[0] != '-'),
                    obj_path, ": material '", m.name, "': texture path '", m.diffuse_texture,
                    "' cannot be written to an MTL file");
  }

  if (!mtl_file_name.empty()) {
    std::string mtl = "# written by panoptic3d\n";
    auto put3 = [&](const char* key, const std::array<float, 3>& c) {
      mtl += key;
      for (float f : c) {
        mtl += ' ';
        put_float(&mtl, f);
      }
      mtl += '\n';
    };
    for (const Material& m : model.materials) {
      mtl += str_cat("\nnewmtl ", m.name, "\n");
      put3("Ka", m.ambient);
      put3("Kd", m.diffuse);
      put3("Ks", m.specular);
      mtl += "Ns ";
      put_float(&mtl, m.shininess);
      mtl += "\nd ";
      put_float(&mtl, m.opacity);
      mtl += '\n';
      if (!m.diffuse_texture.empty()) mtl += str_cat("map_Kd ", m.diffuse_texture, "\n");
    }
    const std::filesystem::path folder = std::filesystem::path(obj_path).parent_path();
    write_file_atomic((folder / mtl_file_name).string(), mtl);
  }

  std::string obj = "# written by panoptic3d\n";
  if (!mtl_file_name.empty()) obj += str_cat("mtllib ", mtl_file_name, "\n");
  for (const auto& p : model.positions) {
    obj += 'v';
    for (float f : p) {
      obj += ' ';
      put_float(&obj, f);
    }
    obj += '\n';
  }
  for (const auto& t : model.texcoords) {
    obj += "vt ";
    put_float(&obj, t[0]);
    obj += ' ';
    put_float(&obj, t[1]);
    obj += '\n';
  }
  for (const auto& n : model.normals) {
    obj += "vn";
    for (float f : n) {
      obj += ' ';
      put_float(&obj, f);
    }
    obj += '\n';
  }
  int32_t current = -1;
  auto put_face = [&](const ObjModel::Face& f) {
    if (f.material != current) {
      current = f.material;
      obj += str_cat("usemtl ", model.materials[static_cast<size_t>(current)].name, "\n");
    }
    obj += 'f';
    for (int k = 0; k < 3; ++k) {
      obj += str_cat(' ', f.v[k] + 1);
      if (f.vt[k] >= 0) {
        obj += str_cat('/', f.vt[k] + 1);
        if (f.vn[k] >= 0) obj += str_cat('/', f.vn[k] + 1);
      } else if (f.vn[k] >= 0) {
        obj += str_cat("//", f.vn[k] + 1);
      }
    }
    obj += '\n';
  };
  for (const auto& f : model.faces) {
    if (f.material == -1) put_face(f);
  }
  for (const auto& f : model.faces) {
    if (f.material != -1) put_face(f);
  }
  write_file_atomic(obj_path, obj);
}

Mesh to_mesh(const ObjModel& model) {
  const std::string what = "obj model";
  check_model(model, what);
  Mesh mesh;
  if (model.faces.empty()) {
    mesh.positions = model.positions;
    mesh.validate(what);
    return mesh;
  }
  bool all_normals = true;
  for (const auto& f : model.faces) {
    for (int32_t n : f.vn) all_normals = all_normals && n >= 0;
  }
  const bool colored = !model.materials.empty();
  auto color_of = [&](int32_t material) {
    const std::array<float, 3> kd =
        material >= 0 ? model.materials[static_cast<size_t>(material)].diffuse : Material().diffuse;
    std::array<uint8_t, 3> c;
    for (int k = 0; k < 3; ++k) {
      const float v = std::isfinite(kd[k]) ? std::round(kd[k] * 255.0f) : 0.0f;
      c[k] = static_cast<uint8_t>(std::clamp(v, 0.0f, 255.0f));
    }
    return c;
  };

  struct Key {
    int32_t v, n, m;
    bool operator==(const Key& o) const { return v == o.v && n == o.n && m == o.m; }
  };
  struct KeyHash {
    size_t operator()(const Key& k) const {
      uint64_t h = static_cast<uint32_t>(k.v);
      h = h * 0x9E3779B97F4A7C15ull ^ static_cast<uint32_t>(k.n);
      h = h * 0x9E3779B97F4A7C15ull ^ static_cast<uint32_t>(k.m);
      return static_cast<size_t>(h ^ (h >> 29));
    }
  };
  std::unordered_map<Key, int32_t, KeyHash> index;
  index.reserve(model.positions.size());
  mesh.faces.reserve(model.faces.size());
  for (const auto& f : model.faces) {
    std::array<int32_t, 3> tri;
    for (int k = 0; k < 3; ++k) {
      const Key key{f.v[k], all_normals ? f.vn[k] : -1, colored ? f.material : -1};
      auto it = index.find(key);
      if (it == index.end()) {
        const int32_t id = static_cast<int32_t>(mesh.positions.size());
        it = index.emplace(key, id).first;
        mesh.positions.push_back(model.positions[static_cast<size_t>(key.v)]);
        if (all_normals) mesh.normals.push_back(model.normals[static_cast<size_t>(key.n)]);
        if (colored) mesh.colors.push_back(color_of(key.m));
      }
      tri[k] = it->second;
    }
    mesh.faces.push_back(tri);
  }
  mesh.validate(what);
  return mesh;
}

}  // namespace p3d::io
