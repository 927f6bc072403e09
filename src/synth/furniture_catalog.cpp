// SPDX-License-Identifier: MIT
#include "synth/furniture_catalog.h"

#include <fnmatch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.h"
#include "io/obj.h"
#include "io/zip.h"

namespace p3d::synth {
namespace {

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(const std::string& s) {
  size_t a = 0, b = s.size();
  while (a < b && std::isspace(static_cast<unsigned char>(s[a]))) ++a;
  while (b > a && std::isspace(static_cast<unsigned char>(s[b - 1]))) --b;
  return s.substr(a, b - a);
}

void append_utf8(std::string& out, uint32_t cp) {
  if (cp < 0x80) {
    out += static_cast<char>(cp);
  } else if (cp < 0x800) {
    out += static_cast<char>(0xC0 | (cp >> 6));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else {
    out += static_cast<char>(0xE0 | (cp >> 12));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  }
}

// "a/b/../c/./d" -> "a/c/d" (zip member names use '/').
std::string normalize_member(const std::string& path) {
  std::vector<std::string> parts;
  std::string cur;
  for (size_t i = 0; i <= path.size(); ++i) {
    if (i == path.size() || path[i] == '/' || path[i] == '\\') {
      if (cur == "..") {
        if (!parts.empty()) parts.pop_back();
      } else if (!cur.empty() && cur != ".") {
        parts.push_back(cur);
      }
      cur.clear();
    } else {
      cur += path[i];
    }
  }
  std::string out;
  for (const auto& p : parts) out += (out.empty() ? "" : "/") + p;
  return out;
}

std::string folder_of(const std::string& member) {
  const size_t slash = member.rfind('/');
  return slash == std::string::npos ? "" : member.substr(0, slash + 1);
}

std::string read_member_text(const io::ZipReader& zip, const std::string& member) {
  const std::vector<uint8_t> bytes = zip.read(member);
  return std::string(bytes.begin(), bytes.end());
}

double parse_double(const std::string& text, const std::string& where) {
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  P3D_CHECK_INPUT(used > 0 && used == trim(text).size() && std::isfinite(v), where, ": not a number: '", text,
                  "'");
  return v;
}

int32_t class_of_name(const std::string& name) {
  static const char* names[] = {"exclude", "cabinet", "bed", "chair", "sofa",
                                "table",   "desk",    "dresser", "lamp", "other"};
  for (int32_t i = 0; i < 10; ++i)
    if (name == names[i]) return i;
  return -1;
}

}  // namespace

std::map<std::string, std::string> parse_properties(const std::string& text, const std::string& name) {
  std::map<std::string, std::string> out;
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const int first_line = line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    // Continuation: an odd number of trailing backslashes.
    auto continues = [](const std::string& l) {
      size_t n = 0;
      while (n < l.size() && l[l.size() - 1 - n] == '\\') ++n;
      return n % 2 == 1;
    };
    std::string logical = line;
    while (continues(logical)) {
      logical.pop_back();
      std::string next;
      if (!std::getline(in, next)) break;
      ++line_no;
      if (!next.empty() && next.back() == '\r') next.pop_back();
      size_t a = 0;
      while (a < next.size() && std::isspace(static_cast<unsigned char>(next[a]))) ++a;
      logical += next.substr(a);
    }
    size_t i = 0;
    while (i < logical.size() && std::isspace(static_cast<unsigned char>(logical[i]))) ++i;
    if (i == logical.size() || logical[i] == '#' || logical[i] == '!') continue;
    std::string key, value;
    bool in_key = true, separator_seen = false;
    for (; i < logical.size(); ++i) {
      char c = logical[i];
      if (in_key && (c == '=' || c == ':' || std::isspace(static_cast<unsigned char>(c)))) {
        in_key = false;
        separator_seen = c == '=' || c == ':';
        while (i + 1 < logical.size() && std::isspace(static_cast<unsigned char>(logical[i + 1]))) ++i;
        if (!separator_seen && i + 1 < logical.size() && (logical[i + 1] == '=' || logical[i + 1] == ':')) {
          ++i;
          while (i + 1 < logical.size() && std::isspace(static_cast<unsigned char>(logical[i + 1]))) ++i;
        }
        continue;
      }
      std::string& dst = in_key ? key : value;
      if (c == '\\' && i + 1 < logical.size()) {
        const char e = logical[++i];
        if (e == 'u') {
          uint32_t cp = 0;
          for (int k = 1; k <= 4; ++k) {
            P3D_CHECK_INPUT(i + k < logical.size() && std::isxdigit(static_cast<unsigned char>(logical[i + k])),
                            name, ":", first_line, ": malformed \\u escape");
            cp = cp * 16 + static_cast<uint32_t>(std::stoi(std::string(1, logical[i + k]), nullptr, 16));
          }
          i += 4;
          append_utf8(dst, cp);
        } else {
          dst += e == 't' ? '\t' : e == 'n' ? '\n' : e == 'r' ? '\r' : e == 'f' ? '\f' : e;
        }
      } else if (static_cast<unsigned char>(c) >= 0x80) {
        // Java reads .properties as ISO-8859-1 (the catalogs' licences have a raw 0xA9 for ©).
        append_utf8(dst, static_cast<unsigned char>(c));
      } else {
        dst += c;
      }
    }
    out[key] = value;
  }
  return out;
}

std::vector<CatalogEntry> read_catalog(const std::string& archive_path) {
  const io::ZipReader zip(archive_path);
  // A furniture library (.sh3f) holds PluginFurnitureCatalog.properties; Sweet Home 3D's own jar
  // holds its default catalog, in the same key format, under the class path of its reader.
  const char* kMembers[] = {"PluginFurnitureCatalog.properties", "com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties"};
  const char* member = nullptr;
  for (const char* m : kMembers)
    if (!member && zip.contains(m)) member = m;
  P3D_CHECK_INPUT(member != nullptr, archive_path,
                  ": no furniture catalog in it (neither PluginFurnitureCatalog.properties nor Sweet Home 3D's "
                  "DefaultFurnitureCatalog.properties)");
  const std::string where = archive_path + ":" + member;
  const auto props = parse_properties(read_member_text(zip, member), where);
  const auto value_or = [&](const std::string& key, const std::string& fallback) {
    auto it = props.find(key);
    return it == props.end() ? fallback : it->second;
  };
  const std::string catalog_license = value_or("license", ""), catalog_creator = value_or("provider", "");
  std::vector<CatalogEntry> out;
  for (int i = 1;; ++i) {
    const std::string suffix = "#" + std::to_string(i);
    auto get = [&](const char* key) -> const std::string* {
      auto it = props.find(key + suffix);
      return it == props.end() ? nullptr : &it->second;
    };
    if (!get("id") && !get("name")) break;
    const std::string* name = get("name");
    const std::string* model = get("model");
    if (!name || !model || !get("width") || !get("depth") || !get("height")) continue;
    CatalogEntry e;
    e.archive = archive_path;
    e.index = i;
    e.id = get("id") ? *get("id") : *name;
    e.name = *name;
    e.category = get("category") ? *get("category") : "";
    e.license = value_or("license" + suffix, catalog_license);
    e.creator = value_or("creator" + suffix, catalog_creator);
    e.model = normalize_member(*model);
    e.width = parse_double(*get("width"), where + ": width" + suffix) / 100.0;
    e.depth = parse_double(*get("depth"), where + ": depth" + suffix) / 100.0;
    e.height = parse_double(*get("height"), where + ": height" + suffix) / 100.0;
    P3D_CHECK_INPUT(e.width > 0 && e.depth > 0 && e.height > 0, where, ": non-positive size of entry ", i);
    e.door_or_window = get("doorOrWindow") && lower(trim(*get("doorOrWindow"))) == "true";
    if (const std::string* rot = get("modelRotation")) {
      std::istringstream rs(*rot);
      for (int k = 0; k < 9; ++k) {
        std::string tok;
        P3D_CHECK_INPUT(static_cast<bool>(rs >> tok), where, ": modelRotation", suffix, " needs 9 numbers");
        e.model_rotation[static_cast<size_t>(k)] = parse_double(tok, where + ": modelRotation" + suffix);
      }
    }
    out.push_back(std::move(e));
  }
  return out;
}

std::vector<ClassRule> read_class_rules(const std::string& path) {
  std::ifstream in(path);
  P3D_CHECK_INPUT(in.good(), path, ": cannot open the furniture class table");
  std::vector<ClassRule> rules;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    std::vector<std::string> fields;
    size_t start = 0;
    for (;;) {
      const size_t bar = t.find('|', start);
      fields.push_back(trim(t.substr(start, bar == std::string::npos ? std::string::npos : bar - start)));
      if (bar == std::string::npos) break;
      start = bar + 1;
    }
    P3D_CHECK_INPUT(fields.size() == 3, path, ":", line_no, ": expected '<class> | <category> | <name>', got '", t,
                    "'");
    ClassRule r;
    r.semantic = class_of_name(lower(fields[0]));
    P3D_CHECK_INPUT(r.semantic >= 0, path, ":", line_no, ": unknown class '", fields[0], "'");
    r.category = lower(fields[1]);
    r.pattern = lower(fields[2]);
    P3D_CHECK_INPUT(!r.category.empty() && !r.pattern.empty(), path, ":", line_no, ": empty category or name");
    r.line = line_no;
    rules.push_back(r);
  }
  P3D_CHECK_INPUT(!rules.empty(), path, ": no rules");
  return rules;
}

int32_t classify_entry(const std::vector<ClassRule>& rules, const CatalogEntry& entry) {
  if (entry.door_or_window) return 0;
  const std::string name = lower(trim(entry.name));
  const std::string category = lower(trim(entry.category));
  for (const ClassRule& r : rules) {
    const bool cat_ok = r.category == "*" || fnmatch(r.category.c_str(), category.c_str(), 0) == 0;
    if (cat_ok && fnmatch(r.pattern.c_str(), name.c_str(), 0) == 0) return r.semantic;
  }
  return 0;
}

FurnitureMesh load_furniture_mesh(const CatalogEntry& entry) {
  const io::ZipReader zip(entry.archive);
  const std::string where = entry.archive + ":" + entry.model;
  P3D_CHECK_INPUT(zip.contains(entry.model), entry.archive, ": model member '", entry.model, "' is missing");
  const std::string obj_folder = folder_of(entry.model);
  const io::ObjModel obj = io::parse_obj(read_member_text(zip, entry.model), where, [&](const std::string& mtl) {
    // A few catalog models name an MTL file the archive lacks; their faces keep the default
    // material (usemtl names without definition) rather than losing the model.
    const std::string member = normalize_member(obj_folder + mtl);
    return zip.contains(member) ? read_member_text(zip, member) : std::string();
  });
  P3D_CHECK_INPUT(!obj.faces.empty(), where, ": model has no faces");

  FurnitureMesh mesh;
  std::map<std::string, std::shared_ptr<const io::Image8>> textures;
  for (const io::Material& m : obj.materials) {
    FurnitureMesh::Material fm;
    fm.albedo = m.diffuse;
    if (!m.diffuse_texture.empty()) {
      const std::string member = normalize_member(obj_folder + m.diffuse_texture);
      auto it = textures.find(member);
      if (it == textures.end()) {
        std::shared_ptr<const io::Image8> tex;
        if (zip.contains(member)) {
          const std::vector<uint8_t> bytes = zip.read(member);
          tex = std::make_shared<const io::Image8>(
              io::decode_image_rgb8(bytes.data(), bytes.size(), entry.archive + ":" + member));
        }
        it = textures.emplace(member, tex).first;
      }
      fm.texture = it->second;
    }
    mesh.materials.push_back(fm);
  }
  mesh.materials.push_back({});  // faces without material
  const int32_t no_material = static_cast<int32_t>(mesh.materials.size() - 1);

  const auto& r = entry.model_rotation;
  std::vector<std::array<double, 3>> rotated(obj.positions.size());
  std::array<double, 3> lo{1e300, 1e300, 1e300}, hi{-1e300, -1e300, -1e300};
  std::vector<uint8_t> used(obj.positions.size(), 0);
  for (const auto& f : obj.faces)
    for (int32_t v : f.v) used[static_cast<size_t>(v)] = 1;
  for (size_t i = 0; i < obj.positions.size(); ++i) {
    const auto& p = obj.positions[i];
    for (int a = 0; a < 3; ++a) rotated[i][a] = r[a * 3] * p[0] + r[a * 3 + 1] * p[1] + r[a * 3 + 2] * p[2];
    if (!used[i]) continue;
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], rotated[i][a]);
      hi[a] = std::max(hi[a], rotated[i][a]);
    }
  }
  const std::array<double, 3> size{entry.width, entry.height, entry.depth};
  std::array<double, 3> scale{}, shift{};
  for (int a = 0; a < 3; ++a) {
    const double ext = hi[a] - lo[a];
    scale[a] = ext > 1e-9 ? size[a] / ext : 1.0;
    // x, z centred; y from 0.
    shift[a] = a == 1 ? -lo[a] * scale[a] : -(lo[a] + hi[a]) * 0.5 * scale[a];
  }
  mesh.vertices.reserve(obj.faces.size() * 3);
  mesh.uvs.reserve(obj.faces.size() * 3);
  for (const auto& f : obj.faces) {
    for (int k = 0; k < 3; ++k) {
      const auto& p = rotated[static_cast<size_t>(f.v[k])];
      mesh.vertices.push_back({static_cast<float>(p[0] * scale[0] + shift[0]),
                               static_cast<float>(p[1] * scale[1] + shift[1]),
                               static_cast<float>(p[2] * scale[2] + shift[2])});
      mesh.uvs.push_back(f.vt[k] >= 0 ? obj.texcoords[static_cast<size_t>(f.vt[k])] : std::array<float, 2>{0, 0});
    }
    mesh.material.push_back(f.material >= 0 ? f.material : no_material);
  }
  return mesh;
}

FurnitureLibrary::FurnitureLibrary(const std::vector<std::string>& catalogs, const std::string& rules_path) {
  namespace fs = std::filesystem;
  P3D_CHECK_INPUT(!catalogs.empty(), "furniture: no catalog given");
  std::vector<std::string> archives;
  for (const std::string& path : catalogs) {
    std::error_code ec;
    if (fs::is_directory(path, ec)) {
      std::vector<std::string> in_folder;
      for (const auto& de : fs::directory_iterator(path, ec))
        if (de.path().extension() == ".sh3f") in_folder.push_back(de.path().string());
      P3D_CHECK_INPUT(!ec, path, ": cannot list the furniture folder: ", ec.message());
      P3D_CHECK_INPUT(!in_folder.empty(), path, ": no .sh3f furniture archives in it (install sweethome3d-furniture)");
      std::sort(in_folder.begin(), in_folder.end());
      archives.insert(archives.end(), in_folder.begin(), in_folder.end());
    } else {
      P3D_CHECK_INPUT(fs::is_regular_file(path, ec), path,
                      ": no such furniture catalog (a folder of .sh3f archives, an .sh3f, or sweethome3d.jar of the "
                      "sweethome3d package)");
      archives.push_back(path);
    }
  }
  const std::vector<ClassRule> rules = read_class_rules(rules_path);
  for (const auto& a : archives) {
    for (auto& e : read_catalog(a)) {
      semantic_.push_back(classify_entry(rules, e));
      entries_.push_back(std::move(e));
    }
  }
  for (int32_t c = 1; c <= 9; ++c) {
    std::vector<size_t> members;
    for (size_t i = 0; i < entries_.size(); ++i)
      if (semantic_[i] == c) members.push_back(i);
    std::sort(members.begin(), members.end(), [&](size_t a, size_t b) {
      return std::tie(entries_[a].id, entries_[a].archive) < std::tie(entries_[b].id, entries_[b].archive);
    });
    auto& shared = by_class_[c][static_cast<size_t>(ModelSplit::kShared)];
    auto& held_out = by_class_[c][static_cast<size_t>(ModelSplit::kHeldOut)];
    // Every 10th model (position 7 of each block of 10 of the sorted ids) is held out.
    for (size_t k = 0; k < members.size(); ++k) (k % 10 == 7 ? held_out : shared).push_back(members[k]);
    // A class of 2..7 models still holds one out, so every class is in the unseen-model rooms.
    if (members.size() >= 2 && held_out.empty()) {
      held_out.push_back(shared.back());
      shared.pop_back();
    }
  }
  for (size_t i = 0; i < entries_.size(); ++i)
    if (semantic_[i] == 0) by_class_[0][0].push_back(i);
}

const std::vector<size_t>& FurnitureLibrary::models(int32_t semantic, ModelSplit split) const {
  if (semantic < 0 || semantic > 9) throw InputError(str_cat("furniture: class ", semantic, " out of range"));
  return by_class_[static_cast<size_t>(semantic)][static_cast<size_t>(split)];
}

std::array<std::array<int, 2>, 10> FurnitureLibrary::counts() const {
  std::array<std::array<int, 2>, 10> out{};
  for (size_t c = 0; c < 10; ++c)
    for (size_t s = 0; s < 2; ++s) out[c][s] = static_cast<int>(by_class_[c][s].size());
  return out;
}

std::shared_ptr<const FurnitureMesh> FurnitureLibrary::mesh(size_t i) const {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = cache_.find(i);
    if (it != cache_.end()) return it->second;
  }
  auto m = std::make_shared<const FurnitureMesh>(load_furniture_mesh(entries_.at(i)));
  std::lock_guard<std::mutex> lock(mutex_);
  return cache_.emplace(i, m).first->second;
}

}  // namespace p3d::synth
