// SPDX-License-Identifier: MIT
#include "io/obj.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <string_view>
#include <unordered_map>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::io {
namespace {

// ---------------------------------------------------------------------------------------------
// Line and token handling shared by the OBJ and MTL parsers

bool is_blank(char c) { return c == ' ' || c == '\t' || c == '\v' || c == '\f' || c == '\r'; }

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_blank(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_blank(s.back())) s.remove_suffix(1);
  return s;
}

/// Yields logical lines: CR stripped, backslash continuations joined, comments removed.
class LineReader {
 public:
  explicit LineReader(const std::string& text) : text_(text) {}

  /// Next logical line in `*line` (comment and surrounding blanks removed); false at the end.
  /// `*line_no` is the 1-based number of its first physical line.
  bool next(std::string* line, int* line_no) {
    if (pos_ >= text_.size()) return false;
    line->clear();
    *line_no = physical_ + 1;
    while (pos_ < text_.size()) {
      size_t end = text_.find('\n', pos_);
      if (end == std::string::npos) end = text_.size();
      std::string_view part(text_.data() + pos_, end - pos_);
      pos_ = end + 1;
      ++physical_;
      while (!part.empty() && part.back() == '\r') part.remove_suffix(1);
      std::string_view body = part;
      while (!body.empty() && is_blank(body.back())) body.remove_suffix(1);
      if (!body.empty() && body.back() == '\\') {
        body.remove_suffix(1);
        line->append(body.data(), body.size());
        line->push_back(' ');
        continue;
      }
      line->append(part.data(), part.size());
      break;
    }
    const size_t hash = line->find('#');
    if (hash != std::string::npos) line->resize(hash);
    const std::string_view t = trim(*line);
    *line = std::string(t);
    return true;
  }

 private:
  const std::string& text_;
  size_t pos_ = 0;
  int physical_ = 0;
};

struct Token {
  std::string_view text;
  size_t offset;  // into the line
};

std::vector<Token> tokenize(std::string_view line) {
  std::vector<Token> out;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_blank(line[i])) ++i;
    size_t j = i;
    while (j < line.size() && !is_blank(line[j])) ++j;
    if (j > i) out.push_back({line.substr(i, j - i), i});
    i = j;
  }
  return out;
}

bool parse_float(std::string_view s, float* out) {
  const char* b = s.data();
  const char* e = s.data() + s.size();
  if (b < e && *b == '+') ++b;
  const auto r = std::from_chars(b, e, *out);
  return r.ec == std::errc() && r.ptr == e && b < e;
}

std::string shown(std::string_view s) {
  return s.size() > 40 ? str_cat(s.substr(0, 40), "...") : std::string(s);
}

/// Parses tokens[first..] as exactly one of the allowed counts of finite floats.
std::vector<float> parse_floats(const std::vector<Token>& tokens, size_t first, size_t min_count,
                                size_t max_count, const std::string& where) {
  const size_t n = tokens.size() - first;
  P3D_CHECK_INPUT(
      n >= min_count && n <= max_count, where, ": '", tokens[0].text, "' needs ",
      min_count == max_count ? str_cat(min_count) : str_cat(min_count, " to ", max_count),
      " numbers, got ", n);
  std::vector<float> v(n);
  for (size_t i = 0; i < n; ++i) {
    const std::string_view t = tokens[first + i].text;
    P3D_CHECK_INPUT(parse_float(t, &v[i]), where, ": '", tokens[0].text, "': invalid number '",
                    shown(t), "'");
    P3D_CHECK_INPUT(std::isfinite(v[i]), where, ": '", tokens[0].text, "': non-finite value '",
                    shown(t), "'");
  }
  return v;
}

/// The rest of the line after the keyword token, trimmed.
std::string rest_of_line(const std::string& line, const std::vector<Token>& tokens) {
  if (tokens.size() < 2) return std::string();
  return std::string(trim(std::string_view(line).substr(tokens[1].offset)));
}

bool is_ignored_obj_statement(std::string_view k) {
  static const char* const kIgnored[] = {
      "o",         "g",     "s",      "mg",    "l",        "p",        "usemap",
      "maplib",    "vp",    "cstype", "deg",   "bmat",     "step",     "curv",
      "curv2",     "surf",  "parm",   "trim",  "hole",     "scrv",     "sp",
      "end",       "con",   "lod",    "bevel", "c_interp", "d_interp", "shadow_obj",
      "trace_obj", "ctech", "stech",  "call",  "csh",      "res"};
  for (const char* s : kIgnored) {
    if (k == s) return true;
  }
  return false;
}

// ---------------------------------------------------------------------------------------------
// MTL helpers

std::array<float, 3> parse_color(const std::vector<Token>& tokens, const std::string& where,
                                 const std::array<float, 3>& current) {
  if (tokens.size() >= 2 && (tokens[1].text == "spectral" || tokens[1].text == "xyz")) {
    return current;  // spectral curves / CIE XYZ are not converted; keep the previous value
  }
  const std::vector<float> v = parse_floats(tokens, 1, 1, 3, where);
  P3D_CHECK_INPUT(v.size() != 2, where, ": '", tokens[0].text, "' needs 1 or 3 numbers, got 2");
  if (v.size() == 1) return {v[0], v[0], v[0]};
  return {v[0], v[1], v[2]};
}

/// map_Kd [options] file: returns the file name with the options removed.
std::string parse_texture(const std::string& line, const std::vector<Token>& tokens,
                          const std::string& where) {
  // Option name -> number of arguments; -o/-s/-t take 1 to 3 numbers (marked 3, numeric).
  struct Opt {
    const char* name;
    int args;
    bool numeric_1_to_3;
  };
  static const Opt kOpts[] = {{"-blendu", 1, false}, {"-blendv", 1, false}, {"-boost", 1, false},
                              {"-cc", 1, false},     {"-clamp", 1, false},  {"-imfchan", 1, false},
                              {"-texres", 1, false}, {"-bm", 1, false},     {"-type", 1, false},
                              {"-mm", 2, false},     {"-o", 3, true},       {"-s", 3, true},
                              {"-t", 3, true}};
  size_t i = 1;
  while (i < tokens.size()) {
    const Opt* opt = nullptr;
    for (const Opt& o : kOpts) {
      if (tokens[i].text == o.name) opt = &o;
    }
    if (opt == nullptr) break;  // first non-option token starts the file name
    ++i;
    if (opt->numeric_1_to_3) {
      int taken = 0;
      float f;
      while (taken < 3 && i < tokens.size() && parse_float(tokens[i].text, &f)) {
        ++i;
        ++taken;
      }
      P3D_CHECK_INPUT(taken >= 1, where, ": '", tokens[0].text, "': option ", opt->name,
                      " needs 1 to 3 numbers");
    } else {
      P3D_CHECK_INPUT(i + static_cast<size_t>(opt->args) <= tokens.size(), where, ": '",
                      tokens[0].text, "': option ", opt->name, " needs ", opt->args,
                      " argument(s)");
      i += static_cast<size_t>(opt->args);
    }
  }
  P3D_CHECK_INPUT(i < tokens.size(), where, ": '", tokens[0].text, "' has no file name");
  return std::string(trim(std::string_view(line).substr(tokens[i].offset)));
}

// ---------------------------------------------------------------------------------------------
// Writer helpers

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
  std::vector<Material> out;
  LineReader reader(text);
  std::string line;
  int line_no = 0;
  while (reader.next(&line, &line_no)) {
    const std::vector<Token> tokens = tokenize(line);
    if (tokens.empty()) continue;
    const std::string_view key = tokens[0].text;
    const std::string where = str_cat(name, ":", line_no);
    if (key == "newmtl") {
      Material m;
      m.name = rest_of_line(line, tokens);
      P3D_CHECK_INPUT(!m.name.empty(), where, ": 'newmtl' without a material name");
      out.push_back(std::move(m));
      continue;
    }
    const bool known = key == "Ka" || key == "Kd" || key == "Ks" || key == "Ns" || key == "d" ||
                       key == "Tr" || key == "map_Kd";
    if (!known) continue;       // illum, Ke, Ni, other maps, PBR extensions: not needed
    if (out.empty()) continue;  // Blender writes a stray "Ns" before the first newmtl
    Material& m = out.back();
    if (key == "Ka") {
      m.ambient = parse_color(tokens, where, m.ambient);
    } else if (key == "Kd") {
      m.diffuse = parse_color(tokens, where, m.diffuse);
    } else if (key == "Ks") {
      m.specular = parse_color(tokens, where, m.specular);
    } else if (key == "Ns") {
      m.shininess = parse_floats(tokens, 1, 1, 1, where)[0];
    } else if (key == "d") {
      const size_t first = tokens.size() >= 2 && tokens[1].text == "-halo" ? 2 : 1;
      m.opacity = parse_floats(tokens, first, 1, 1, where)[0];
    } else if (key == "Tr") {
      m.opacity = 1.0f - parse_floats(tokens, 1, 1, 1, where)[0];
    } else {
      m.diffuse_texture = parse_texture(line, tokens, where);
    }
  }
  return out;
}

ObjModel parse_obj(const std::string& text, const std::string& name,
                   const std::function<std::string(const std::string& mtl_file)>& load_mtl) {
  ObjModel model;
  std::unordered_map<std::string, int32_t> material_index;
  std::vector<bool> placeholder;  // created by usemtl, not (yet) defined by an MTL file
  int32_t current_material = -1;

  auto add_materials = [&](std::vector<Material> mats) {
    for (Material& m : mats) {
      const auto it = material_index.find(m.name);
      if (it == material_index.end()) {
        material_index.emplace(m.name, static_cast<int32_t>(model.materials.size()));
        model.materials.push_back(std::move(m));
        placeholder.push_back(false);
      } else if (placeholder[static_cast<size_t>(it->second)]) {
        model.materials[static_cast<size_t>(it->second)] = std::move(m);
        placeholder[static_cast<size_t>(it->second)] = false;
      }
    }
  };

  struct Corner {
    int32_t v, vt, vn;
  };
  std::vector<Corner> corners;

  // Resolves a 1-based or negative (relative) index against `count` elements read so far.
  auto resolve = [&](std::string_view s, size_t count, const char* what,
                     const std::string& where) -> int32_t {
    int64_t i = 0;
    const auto r = std::from_chars(s.data(), s.data() + s.size(), i);
    P3D_CHECK_INPUT(r.ec == std::errc() && r.ptr == s.data() + s.size() && !s.empty(), where,
                    ": invalid ", what, " index '", shown(s), "'");
    P3D_CHECK_INPUT(i != 0, where, ": ", what, " index 0 (OBJ indices start at 1)");
    const int64_t n = static_cast<int64_t>(count);
    // Positive indices may refer to elements defined further down (some exporters write all
    // faces before their texture coordinates); they are range-checked once the file is read.
    P3D_CHECK_INPUT(i <= INT32_MAX, where, ": ", what, " index ", i, " out of range");
    const int64_t resolved = i > 0 ? i - 1 : n + i;
    P3D_CHECK_INPUT(resolved >= 0, where, ": ", what, " index ", i, " out of range (", n,
                    " defined so far)");
    return static_cast<int32_t>(resolved);
  };
  std::vector<int> face_line;  // source line of each triangle, for the final range check

  LineReader reader(text);
  std::string line;
  int line_no = 0;
  while (reader.next(&line, &line_no)) {
    const std::vector<Token> tokens = tokenize(line);
    if (tokens.empty()) continue;
    const std::string_view key = tokens[0].text;
    const std::string where = str_cat(name, ":", line_no);
    if (key == "v") {
      const std::vector<float> v = parse_floats(tokens, 1, 3, 7, where);
      model.positions.push_back({v[0], v[1], v[2]});
    } else if (key == "vt") {
      const std::vector<float> v = parse_floats(tokens, 1, 1, 3, where);
      model.texcoords.push_back({v[0], v.size() > 1 ? v[1] : 0.0f});
    } else if (key == "vn") {
      const std::vector<float> v = parse_floats(tokens, 1, 3, 3, where);
      model.normals.push_back({v[0], v[1], v[2]});
    } else if (key == "f" || key == "fo") {
      // Faces with fewer than 3 corners (exporters emit 2-corner "faces" for edges) are
      // checked but make no triangle.
      corners.clear();
      for (size_t t = 1; t < tokens.size(); ++t) {
        const std::string_view c = tokens[t].text;
        const size_t s1 = c.find('/');
        const size_t s2 = s1 == std::string_view::npos ? s1 : c.find('/', s1 + 1);
        P3D_CHECK_INPUT(
            s2 == std::string_view::npos || c.find('/', s2 + 1) == std::string_view::npos, where,
            ": malformed face corner '", shown(c), "'");
        Corner k{-1, -1, -1};
        k.v = resolve(c.substr(0, s1), model.positions.size(), "vertex", where);
        if (s1 != std::string_view::npos) {
          const std::string_view vt =
              c.substr(s1 + 1, s2 == std::string_view::npos ? std::string_view::npos : s2 - s1 - 1);
          if (!vt.empty()) k.vt = resolve(vt, model.texcoords.size(), "texcoord", where);
          P3D_CHECK_INPUT(!vt.empty() || s2 != std::string_view::npos, where,
                          ": malformed face corner '", shown(c), "'");
          if (s2 != std::string_view::npos) {
            k.vn = resolve(c.substr(s2 + 1), model.normals.size(), "normal", where);
          }
        }
        corners.push_back(k);
      }
      for (size_t i = 1; i + 1 < corners.size(); ++i) {
        ObjModel::Face f;
        const Corner* tri[3] = {&corners[0], &corners[i], &corners[i + 1]};
        for (int k = 0; k < 3; ++k) {
          f.v[k] = tri[k]->v;
          f.vt[k] = tri[k]->vt;
          f.vn[k] = tri[k]->vn;
        }
        f.material = current_material;
        model.faces.push_back(f);
        face_line.push_back(line_no);
      }
    } else if (key == "usemtl") {
      const std::string mat = rest_of_line(line, tokens);
      P3D_CHECK_INPUT(!mat.empty(), where, ": 'usemtl' without a material name");
      const auto it = material_index.find(mat);
      if (it != material_index.end()) {
        current_material = it->second;
      } else {
        current_material = static_cast<int32_t>(model.materials.size());
        material_index.emplace(mat, current_material);
        Material m;
        m.name = mat;
        model.materials.push_back(std::move(m));
        placeholder.push_back(true);
      }
    } else if (key == "mtllib") {
      if (!load_mtl) continue;
      for (size_t t = 1; t < tokens.size(); ++t) {
        const std::string file(tokens[t].text);
        std::vector<Material> mats;
        try {
          mats = parse_mtl(load_mtl(file), file);
        } catch (const InputError& e) {
          throw InputError(str_cat(where, ": mtllib '", file, "': ", e.what()));
        }
        add_materials(std::move(mats));
      }
    } else if (!is_ignored_obj_statement(key)) {
      throw InputError(str_cat(where, ": unknown statement '", shown(key), "'"));
    }
  }
  auto check = [&](int32_t i, size_t n, const char* what, size_t face) {
    P3D_CHECK_INPUT(i < 0 || static_cast<size_t>(i) < n, name, ":", face_line[face], ": ", what,
                    " index ", int64_t{i} + 1, " out of range (the file defines ", n, ")");
  };
  for (size_t f = 0; f < model.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) {
      check(model.faces[f].v[k], model.positions.size(), "vertex", f);
      check(model.faces[f].vt[k], model.texcoords.size(), "texcoord", f);
      check(model.faces[f].vn[k], model.normals.size(), "normal", f);
    }
  }
  return model;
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
