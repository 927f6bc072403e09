// SPDX-License-Identifier: MIT
#include "io/ply.h"

#include <algorithm>
#include <cfloat>
#include <charconv>
#include <cmath>
#include <cstring>
#include <initializer_list>
#include <string_view>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::io {
namespace {

// ---------------------------------------------------------------------------------------------
// Scalar types and header model

enum class Scalar { kInt8, kUInt8, kInt16, kUInt16, kInt32, kUInt32, kFloat32, kFloat64 };

bool parse_scalar(std::string_view s, Scalar* out) {
  struct Entry {
    const char* a;
    const char* b;
    Scalar t;
  };
  static const Entry kTable[] = {
      {"char", "int8", Scalar::kInt8},        {"uchar", "uint8", Scalar::kUInt8},
      {"short", "int16", Scalar::kInt16},     {"ushort", "uint16", Scalar::kUInt16},
      {"int", "int32", Scalar::kInt32},       {"uint", "uint32", Scalar::kUInt32},
      {"float", "float32", Scalar::kFloat32}, {"double", "float64", Scalar::kFloat64},
  };
  for (const Entry& e : kTable) {
    if (s == e.a || s == e.b) {
      *out = e.t;
      return true;
    }
  }
  return false;
}

size_t scalar_size(Scalar t) {
  switch (t) {
    case Scalar::kInt8:
    case Scalar::kUInt8:
      return 1;
    case Scalar::kInt16:
    case Scalar::kUInt16:
      return 2;
    case Scalar::kInt32:
    case Scalar::kUInt32:
    case Scalar::kFloat32:
      return 4;
    case Scalar::kFloat64:
      return 8;
  }
  return 0;
}

const char* scalar_name(Scalar t) {
  switch (t) {
    case Scalar::kInt8:
      return "char";
    case Scalar::kUInt8:
      return "uchar";
    case Scalar::kInt16:
      return "short";
    case Scalar::kUInt16:
      return "ushort";
    case Scalar::kInt32:
      return "int";
    case Scalar::kUInt32:
      return "uint";
    case Scalar::kFloat32:
      return "float";
    case Scalar::kFloat64:
      return "double";
  }
  return "?";
}

bool is_integer(Scalar t) { return t != Scalar::kFloat32 && t != Scalar::kFloat64; }

enum class Encoding { kAscii, kBinaryLittleEndian, kBinaryBigEndian };

struct Property {
  std::string name;
  bool is_list = false;
  Scalar type = Scalar::kFloat32;      // scalar type, or list item type
  Scalar count_type = Scalar::kUInt8;  // list length type
};

struct Element {
  std::string name;
  uint64_t count = 0;
  std::vector<Property> props;
  int header_line = 0;
};

struct Header {
  Encoding encoding = Encoding::kAscii;
  std::vector<Element> elements;
  size_t body_offset = 0;
};

// Elements larger than this are rejected before any size arithmetic (the byte check below is
// the real guard; this only keeps products far from overflow).
constexpr uint64_t kMaxElementCount = uint64_t{1} << 40;

std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> words;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    if (j > i) words.push_back(line.substr(i, j - i));
    i = j;
  }
  return words;
}

Header parse_header(const uint8_t* data, size_t size, const std::string& name) {
  Header h;
  const char* text = reinterpret_cast<const char*>(data);
  size_t pos = 0;
  int line_no = 0;
  bool have_format = false;
  bool done = false;
  while (!done) {
    P3D_CHECK_INPUT(pos < size, name, ": PLY header has no 'end_header' line");
    const void* nl = std::memchr(text + pos, '\n', size - pos);
    P3D_CHECK_INPUT(nl != nullptr, name, ": PLY header has no 'end_header' line");
    const size_t end = static_cast<size_t>(static_cast<const char*>(nl) - text);
    std::string_view line(text + pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);

    if (line_no == 1) {
      P3D_CHECK_INPUT(line == "ply", name, ": not a PLY file (first line is not 'ply')");
      continue;
    }
    const auto words = split_words(line);
    if (words.empty()) continue;
    const std::string_view key = words[0];
    if (key == "comment" || key == "obj_info") continue;
    if (key == "end_header") {
      P3D_CHECK_INPUT(words.size() == 1, name, ": header line ", line_no,
                      ": unexpected text after 'end_header'");
      done = true;
    } else if (key == "format") {
      P3D_CHECK_INPUT(!have_format, name, ": header line ", line_no, ": second 'format' line");
      P3D_CHECK_INPUT(words.size() == 3, name, ": header line ", line_no,
                      ": expected 'format <encoding> 1.0'");
      if (words[1] == "ascii") {
        h.encoding = Encoding::kAscii;
      } else if (words[1] == "binary_little_endian") {
        h.encoding = Encoding::kBinaryLittleEndian;
      } else if (words[1] == "binary_big_endian") {
        h.encoding = Encoding::kBinaryBigEndian;
      } else {
        throw InputError(
            str_cat(name, ": header line ", line_no, ": unknown format '", words[1], "'"));
      }
      P3D_CHECK_INPUT(words[2] == "1.0" || words[2] == "1", name, ": header line ", line_no,
                      ": unsupported PLY version '", words[2], "'");
      have_format = true;
    } else if (key == "element") {
      P3D_CHECK_INPUT(words.size() == 3, name, ": header line ", line_no,
                      ": expected 'element <name> <count>'");
      Element e;
      e.name = std::string(words[1]);
      e.header_line = line_no;
      const std::string_view c = words[2];
      const auto r = std::from_chars(c.data(), c.data() + c.size(), e.count);
      P3D_CHECK_INPUT(r.ec == std::errc() && r.ptr == c.data() + c.size(), name, ": header line ",
                      line_no, ": element '", e.name, "': invalid count '", c, "'");
      P3D_CHECK_INPUT(e.count <= kMaxElementCount, name, ": header line ", line_no, ": element '",
                      e.name, "': absurd count ", e.count);
      for (const Element& other : h.elements) {
        P3D_CHECK_INPUT(other.name != e.name, name, ": header line ", line_no,
                        ": duplicate element '", e.name, "'");
      }
      h.elements.push_back(std::move(e));
    } else if (key == "property") {
      P3D_CHECK_INPUT(!h.elements.empty(), name, ": header line ", line_no,
                      ": 'property' before any 'element'");
      Element& e = h.elements.back();
      Property p;
      if (words.size() >= 2 && words[1] == "list") {
        P3D_CHECK_INPUT(words.size() == 5, name, ": header line ", line_no,
                        ": expected 'property list <count type> <item type> <name>'");
        p.is_list = true;
        P3D_CHECK_INPUT(parse_scalar(words[2], &p.count_type), name, ": header line ", line_no,
                        ": unknown property type '", words[2], "'");
        P3D_CHECK_INPUT(is_integer(p.count_type), name, ": header line ", line_no,
                        ": list count type must be an integer type, not '", words[2], "'");
        P3D_CHECK_INPUT(parse_scalar(words[3], &p.type), name, ": header line ", line_no,
                        ": unknown property type '", words[3], "'");
        p.name = std::string(words[4]);
      } else {
        P3D_CHECK_INPUT(words.size() == 3, name, ": header line ", line_no,
                        ": expected 'property <type> <name>'");
        P3D_CHECK_INPUT(parse_scalar(words[1], &p.type), name, ": header line ", line_no,
                        ": unknown property type '", words[1], "'");
        p.name = std::string(words[2]);
      }
      for (const Property& other : e.props) {
        P3D_CHECK_INPUT(other.name != p.name, name, ": header line ", line_no, ": element '",
                        e.name, "': duplicate property '", p.name, "'");
      }
      e.props.push_back(std::move(p));
    } else {
      throw InputError(str_cat(name, ": header line ", line_no, ": unknown keyword '", key, "'"));
    }
  }
  P3D_CHECK_INPUT(have_format, name, ": PLY header has no 'format' line");
  h.body_offset = pos;
  return h;
}

// ---------------------------------------------------------------------------------------------
// Body reader: one value at a time, as double (exact for every PLY scalar type).

struct Where {
  const Element* element = nullptr;
  uint64_t row = 0;
  const Property* prop = nullptr;
};

class BodyReader {
 public:
  BodyReader(const uint8_t* data, size_t size, Encoding enc, const std::string& name)
      : data_(data), size_(size), enc_(enc), name_(name) {}

  size_t offset() const { return pos_; }
  size_t remaining() const { return size_ - pos_; }

  /// Reads one scalar of type `t`.
  double read(Scalar t, const Where& w) {
    return enc_ == Encoding::kAscii ? read_ascii(t, w) : read_binary(t, w);
  }

  /// Skips `n` scalars of type `t` (the items of an unused list).
  void skip(Scalar t, uint64_t n, const Where& w) {
    if (enc_ == Encoding::kAscii) {
      for (uint64_t i = 0; i < n; ++i) read_ascii(t, w);
      return;
    }
    const size_t sz = scalar_size(t);
    if (n > remaining() / sz)
      fail(w, str_cat("truncated body (list of ", n, " ", scalar_name(t), " needs ", n * sz,
                      " bytes, ", remaining(), " left)"));
    pos_ += static_cast<size_t>(n) * sz;
  }

  /// Throws unless only whitespace (ascii) or nothing (binary) is left.
  void expect_end(const std::string& last_element) {
    if (enc_ == Encoding::kAscii) {
      skip_space();
      P3D_CHECK_INPUT(pos_ == size_, name_, ": unexpected data after the last element '",
                      last_element, "' at byte ", pos_, " (element counts too small?)");
    } else {
      P3D_CHECK_INPUT(pos_ == size_, name_, ": ", size_ - pos_,
                      " unexpected bytes after the last element '", last_element,
                      "' (element counts too small?)");
    }
  }

  [[noreturn]] void fail(const Where& w, const std::string& what) const {
    std::string where = str_cat(name_, ": element '", w.element->name, "' row ", w.row);
    if (w.prop != nullptr) where += str_cat(" property '", w.prop->name, "'");
    throw InputError(str_cat(where, ": ", what));
  }

 private:
  static bool is_space(uint8_t c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
  }
  void skip_space() {
    while (pos_ < size_ && is_space(data_[pos_])) ++pos_;
  }

  double read_binary(Scalar t, const Where& w) {
    const size_t sz = scalar_size(t);
    if (remaining() < sz) {
      fail(w, str_cat("truncated body (", scalar_name(t), " at byte ", pos_, " needs ", sz,
                      " bytes, ", remaining(), " left)"));
    }
    uint8_t b[8];
    if (enc_ == Encoding::kBinaryBigEndian) {
      for (size_t i = 0; i < sz; ++i) b[i] = data_[pos_ + sz - 1 - i];
    } else {
      std::memcpy(b, data_ + pos_, sz);
    }
    pos_ += sz;
    // Assemble from little-endian bytes so the result does not depend on the host byte order.
    uint64_t u = 0;
    for (size_t i = 0; i < sz; ++i) u |= static_cast<uint64_t>(b[i]) << (8 * i);
    switch (t) {
      case Scalar::kInt8:
        return static_cast<int8_t>(static_cast<uint8_t>(u));
      case Scalar::kUInt8:
        return static_cast<uint8_t>(u);
      case Scalar::kInt16:
        return static_cast<int16_t>(static_cast<uint16_t>(u));
      case Scalar::kUInt16:
        return static_cast<uint16_t>(u);
      case Scalar::kInt32:
        return static_cast<int32_t>(static_cast<uint32_t>(u));
      case Scalar::kUInt32:
        return static_cast<uint32_t>(u);
      case Scalar::kFloat32: {
        const uint32_t bits = static_cast<uint32_t>(u);
        float f;
        std::memcpy(&f, &bits, 4);
        return f;
      }
      case Scalar::kFloat64: {
        double d;
        std::memcpy(&d, &u, 8);
        return d;
      }
    }
    return 0;
  }

  double read_ascii(Scalar t, const Where& w) {
    skip_space();
    if (pos_ >= size_) fail(w, "truncated body (unexpected end of data)");
    const size_t start = pos_;
    while (pos_ < size_ && !is_space(data_[pos_])) ++pos_;
    const char* b = reinterpret_cast<const char*>(data_ + start);
    const char* e = reinterpret_cast<const char*>(data_ + pos_);
    const std::string_view token(b, static_cast<size_t>(e - b));
    if (b < e && *b == '+') ++b;  // from_chars does not accept a leading '+'
    auto bad = [&](const char* why) {
      const std::string shown =
          token.size() > 32 ? str_cat(token.substr(0, 32), "...") : std::string(token);
      fail(w, str_cat(why, " ", scalar_name(t), " '", shown, "'"));
    };
    if (is_integer(t)) {
      int64_t v = 0;
      const auto r = std::from_chars(b, e, v);
      if (r.ec != std::errc() || r.ptr != e) bad("invalid");
      int64_t lo = 0, hi = 0;
      switch (t) {
        case Scalar::kInt8:
          lo = INT8_MIN;
          hi = INT8_MAX;
          break;
        case Scalar::kUInt8:
          lo = 0;
          hi = UINT8_MAX;
          break;
        case Scalar::kInt16:
          lo = INT16_MIN;
          hi = INT16_MAX;
          break;
        case Scalar::kUInt16:
          lo = 0;
          hi = UINT16_MAX;
          break;
        case Scalar::kInt32:
          lo = INT32_MIN;
          hi = INT32_MAX;
          break;
        default:
          lo = 0;
          hi = UINT32_MAX;
          break;
      }
      if (v < lo || v > hi) bad("out of range for");
      return static_cast<double>(v);
    }
    if (t == Scalar::kFloat32) {
      float f = 0;
      const auto r = std::from_chars(b, e, f);
      if (r.ec != std::errc() || r.ptr != e) bad("invalid");
      return f;
    }
    double d = 0;
    const auto r = std::from_chars(b, e, d);
    if (r.ec != std::errc() || r.ptr != e) bad("invalid");
    return d;
  }

  const uint8_t* data_;
  size_t size_;
  size_t pos_ = 0;
  Encoding enc_;
  const std::string& name_;
};

// ---------------------------------------------------------------------------------------------
// Mapping vertex properties to Mesh arrays

enum class Role { kSkip, kX, kY, kZ, kNX, kNY, kNZ, kRed, kGreen, kBlue, kSemantic, kInstance };

int find_prop(const Element& e, std::initializer_list<const char*> names) {
  for (const char* n : names) {
    for (size_t i = 0; i < e.props.size(); ++i) {
      if (e.props[i].name == n) return static_cast<int>(i);
    }
  }
  return -1;
}

float to_float(double v) {
  if (v > FLT_MAX) return INFINITY;
  if (v < -FLT_MAX) return -INFINITY;
  return static_cast<float>(v);  // NaN stays NaN
}

uint8_t to_color(double v, Scalar t, BodyReader& body, const Where& w) {
  if (!is_integer(t)) {
    if (!std::isfinite(v)) body.fail(w, str_cat("colour value ", v, " is not finite"));
    v = std::round(v * 255.0);
  } else if (t == Scalar::kUInt16 || t == Scalar::kInt16) {
    v = std::round(v / 257.0);
  }
  return static_cast<uint8_t>(std::clamp(v, 0.0, 255.0));
}

int32_t to_label(double v, BodyReader& body, const Where& w) {
  if (!(v >= -2147483648.0 && v <= 2147483647.0 && v == std::floor(v))) {
    body.fail(w, str_cat("label value ", v, " is not an int32 integer"));
  }
  return static_cast<int32_t>(v);
}

void read_vertices(const Element& e, BodyReader& body, Mesh* mesh, const std::string& name) {
  std::vector<Role> roles(e.props.size(), Role::kSkip);
  auto assign = [&](std::initializer_list<const char*> names, Role role) {
    const int i = find_prop(e, names);
    if (i >= 0) roles[static_cast<size_t>(i)] = role;
    return i >= 0;
  };
  auto need_scalar = [&](int i) {
    P3D_CHECK_INPUT(!e.props[static_cast<size_t>(i)].is_list, name, ": element 'vertex' property '",
                    e.props[static_cast<size_t>(i)].name, "' is a list, expected a scalar");
  };
  const char* axis[3] = {"x", "y", "z"};
  for (int k = 0; k < 3; ++k) {
    P3D_CHECK_INPUT(assign({axis[k]}, static_cast<Role>(static_cast<int>(Role::kX) + k)), name,
                    ": element 'vertex' has no property '", axis[k], "'");
  }
  // Triples (normals, colours) must be complete: a partial triple is a malformed file.
  auto triple = [&](const char* const(&names)[3][3], Role first, const char* what) {
    bool any = false, all = true;
    int found[3] = {-1, -1, -1};
    for (int k = 0; k < 3; ++k) {
      found[k] = find_prop(e, {names[0][k], names[1][k], names[2][k]});
      any = any || found[k] >= 0;
      all = all && found[k] >= 0;
    }
    P3D_CHECK_INPUT(!any || all, name, ": element 'vertex' has an incomplete set of ", what,
                    " properties");
    if (!all) return false;
    for (int k = 0; k < 3; ++k) {
      need_scalar(found[k]);
      roles[static_cast<size_t>(found[k])] = static_cast<Role>(static_cast<int>(first) + k);
    }
    return true;
  };
  static const char* const kNormalNames[3][3] = {
      {"nx", "ny", "nz"}, {"normal_x", "normal_y", "normal_z"}, {"nx", "ny", "nz"}};
  static const char* const kColorNames[3][3] = {
      {"red", "green", "blue"}, {"r", "g", "b"}, {"diffuse_red", "diffuse_green", "diffuse_blue"}};
  for (int k = 0; k < 3; ++k) need_scalar(find_prop(e, {axis[k]}));
  const bool has_normals = triple(kNormalNames, Role::kNX, "normal");
  const bool has_colors = triple(kColorNames, Role::kRed, "colour");
  const int sem = find_prop(e, {"semantic", "semantic_label", "label"});
  const int inst = find_prop(e, {"instance", "instance_id", "object_id"});
  if (sem >= 0) {
    need_scalar(sem);
    roles[static_cast<size_t>(sem)] = Role::kSemantic;
  }
  if (inst >= 0) {
    need_scalar(inst);
    roles[static_cast<size_t>(inst)] = Role::kInstance;
  }

  const size_t n = static_cast<size_t>(e.count);
  mesh->positions.resize(n);
  if (has_normals) mesh->normals.resize(n);
  if (has_colors) mesh->colors.resize(n);
  if (sem >= 0) mesh->semantic.resize(n);
  if (inst >= 0) mesh->instance.resize(n);

  Where w;
  w.element = &e;
  for (size_t row = 0; row < n; ++row) {
    w.row = row;
    for (size_t p = 0; p < e.props.size(); ++p) {
      const Property& prop = e.props[p];
      w.prop = &prop;
      if (prop.is_list) {
        const double c = body.read(prop.count_type, w);
        if (c < 0) body.fail(w, str_cat("negative list length ", c));
        body.skip(prop.type, static_cast<uint64_t>(c), w);
        continue;
      }
      const double v = body.read(prop.type, w);
      switch (roles[p]) {
        case Role::kSkip:
          break;
        case Role::kX:
          mesh->positions[row][0] = to_float(v);
          break;
        case Role::kY:
          mesh->positions[row][1] = to_float(v);
          break;
        case Role::kZ:
          mesh->positions[row][2] = to_float(v);
          break;
        case Role::kNX:
          mesh->normals[row][0] = to_float(v);
          break;
        case Role::kNY:
          mesh->normals[row][1] = to_float(v);
          break;
        case Role::kNZ:
          mesh->normals[row][2] = to_float(v);
          break;
        case Role::kRed:
          mesh->colors[row][0] = to_color(v, prop.type, body, w);
          break;
        case Role::kGreen:
          mesh->colors[row][1] = to_color(v, prop.type, body, w);
          break;
        case Role::kBlue:
          mesh->colors[row][2] = to_color(v, prop.type, body, w);
          break;
        case Role::kSemantic:
          mesh->semantic[row] = to_label(v, body, w);
          break;
        case Role::kInstance:
          mesh->instance[row] = to_label(v, body, w);
          break;
      }
    }
    const auto& pos = mesh->positions[row];
    if (!(std::isfinite(pos[0]) && std::isfinite(pos[1]) && std::isfinite(pos[2]))) {
      w.prop = nullptr;
      body.fail(w, str_cat("position (", pos[0], ", ", pos[1], ", ", pos[2], ") is not finite"));
    }
  }
}

void read_faces(const Element& e, BodyReader& body, uint64_t vertex_count, Mesh* mesh,
                const std::string& name) {
  const int idx = find_prop(e, {"vertex_indices", "vertex_index"});
  P3D_CHECK_INPUT(idx >= 0, name,
                  ": element 'face' has no property 'vertex_indices' or 'vertex_index'");
  const Property& list = e.props[static_cast<size_t>(idx)];
  P3D_CHECK_INPUT(list.is_list, name, ": element 'face' property '", list.name, "' is not a list");
  P3D_CHECK_INPUT(is_integer(list.type), name, ": element 'face' property '", list.name,
                  "': index type must be an integer type, not '", scalar_name(list.type), "'");
  mesh->faces.reserve(static_cast<size_t>(e.count));
  std::vector<int32_t> corners;
  Where w;
  w.element = &e;
  for (uint64_t row = 0; row < e.count; ++row) {
    w.row = row;
    for (size_t p = 0; p < e.props.size(); ++p) {
      const Property& prop = e.props[p];
      w.prop = &prop;
      if (!prop.is_list) {
        body.read(prop.type, w);
        continue;
      }
      const double c = body.read(prop.count_type, w);
      if (c < 0) body.fail(w, str_cat("negative list length ", c));
      if (static_cast<int>(p) != idx) {
        body.skip(prop.type, static_cast<uint64_t>(c), w);
        continue;
      }
      // Each index takes at least one byte, so this check also bounds the allocation.
      if (c > static_cast<double>(body.remaining())) {
        body.fail(w, str_cat("truncated body (polygon with ", c, " corners, ", body.remaining(),
                             " bytes left)"));
      }
      const size_t count = static_cast<size_t>(c);
      corners.resize(count);
      for (size_t k = 0; k < count; ++k) {
        const double v = body.read(prop.type, w);
        if (!(v >= 0 && v < static_cast<double>(vertex_count))) {
          body.fail(w, str_cat("vertex index ", v, " out of range [0, ", vertex_count, ")"));
        }
        corners[k] = static_cast<int32_t>(v);
      }
      for (size_t k = 1; k + 1 < count; ++k) {
        mesh->faces.push_back({corners[0], corners[k], corners[k + 1]});
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Writer helpers

void put_u32(std::vector<uint8_t>* out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out->push_back(static_cast<uint8_t>(v >> (8 * i)));
}
void put_f32(std::vector<uint8_t>* out, float f) {
  uint32_t bits;
  std::memcpy(&bits, &f, 4);
  put_u32(out, bits);
}
void put_text(std::vector<uint8_t>* out, std::string_view s) {
  out->insert(out->end(), s.begin(), s.end());
}
void put_ascii_float(std::vector<uint8_t>* out, float f) {
  char buf[64];
  // Shortest representation that parses back to the same float (std::from_chars in the reader).
  const auto r = std::to_chars(buf, buf + sizeof(buf), f);
  out->insert(out->end(), buf, r.ptr);
}
void put_ascii_int(std::vector<uint8_t>* out, int64_t v) {
  char buf[32];
  const auto r = std::to_chars(buf, buf + sizeof(buf), v);
  out->insert(out->end(), buf, r.ptr);
}

}  // namespace

std::vector<uint8_t> encode_ply(const Mesh& mesh, PlyFormat format) {
  mesh.validate("<memory>");
  const bool ascii = format == PlyFormat::kAscii;
  const bool has_n = !mesh.normals.empty();
  const bool has_c = !mesh.colors.empty();
  const bool has_s = !mesh.semantic.empty();
  const bool has_i = !mesh.instance.empty();

  std::string header = "ply\n";
  header += ascii ? "format ascii 1.0\n" : "format binary_little_endian 1.0\n";
  header += "comment written by panoptic3d\n";
  header += str_cat("element vertex ", mesh.positions.size(), "\n");
  header += "property float x\nproperty float y\nproperty float z\n";
  if (has_n) header += "property float nx\nproperty float ny\nproperty float nz\n";
  if (has_c) header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  if (has_s) header += "property int semantic\n";
  if (has_i) header += "property int instance\n";
  if (!mesh.faces.empty()) {
    header += str_cat("element face ", mesh.faces.size(), "\n");
    header += "property list uchar int vertex_indices\n";
  }
  header += "end_header\n";

  std::vector<uint8_t> out;
  const size_t row_bytes =
      12 + (has_n ? 12 : 0) + (has_c ? 3 : 0) + (has_s ? 4 : 0) + (has_i ? 4 : 0);
  out.reserve(header.size() +
              (ascii ? 3 : 1) * (mesh.positions.size() * row_bytes + mesh.faces.size() * 13));
  put_text(&out, header);
  for (size_t v = 0; v < mesh.positions.size(); ++v) {
    if (ascii) {
      auto sep = [&](bool last) { out.push_back(last ? '\n' : ' '); };
      for (int k = 0; k < 3; ++k) {
        put_ascii_float(&out, mesh.positions[v][k]);
        sep(k == 2 && !has_n && !has_c && !has_s && !has_i);
      }
      if (has_n) {
        for (int k = 0; k < 3; ++k) {
          put_ascii_float(&out, mesh.normals[v][k]);
          sep(k == 2 && !has_c && !has_s && !has_i);
        }
      }
      if (has_c) {
        for (int k = 0; k < 3; ++k) {
          put_ascii_int(&out, mesh.colors[v][k]);
          sep(k == 2 && !has_s && !has_i);
        }
      }
      if (has_s) {
        put_ascii_int(&out, mesh.semantic[v]);
        sep(!has_i);
      }
      if (has_i) {
        put_ascii_int(&out, mesh.instance[v]);
        sep(true);
      }
    } else {
      for (int k = 0; k < 3; ++k) put_f32(&out, mesh.positions[v][k]);
      if (has_n) {
        for (int k = 0; k < 3; ++k) put_f32(&out, mesh.normals[v][k]);
      }
      if (has_c) {
        for (int k = 0; k < 3; ++k) out.push_back(mesh.colors[v][k]);
      }
      if (has_s) put_u32(&out, static_cast<uint32_t>(mesh.semantic[v]));
      if (has_i) put_u32(&out, static_cast<uint32_t>(mesh.instance[v]));
    }
  }
  for (const auto& f : mesh.faces) {
    if (ascii) {
      put_text(&out, "3");
      for (int k = 0; k < 3; ++k) {
        out.push_back(' ');
        put_ascii_int(&out, f[k]);
      }
      out.push_back('\n');
    } else {
      out.push_back(3);
      for (int k = 0; k < 3; ++k) put_u32(&out, static_cast<uint32_t>(f[k]));
    }
  }
  return out;
}

void write_ply(const std::string& path, const Mesh& mesh, PlyFormat format) {
  mesh.validate(path);
  write_file_atomic(path, encode_ply(mesh, format));
}

Mesh decode_ply(const uint8_t* data, size_t size, const std::string& name) {
  const Header h = parse_header(data, size, name);
  const uint8_t* body_data = data + h.body_offset;
  const size_t body_size = size - h.body_offset;

  const Element* vertex = nullptr;
  for (const Element& e : h.elements) {
    if (e.name == "vertex") vertex = &e;
  }
  P3D_CHECK_INPUT(vertex != nullptr, name, ": PLY file has no 'vertex' element");
  P3D_CHECK_INPUT(vertex->count <= static_cast<uint64_t>(INT32_MAX), name,
                  ": element 'vertex': ", vertex->count, " vertices exceed the int32 index limit");

  // Before allocating anything, check that the body could hold the declared rows: every scalar
  // and list length takes at least its size in binary, and at least one character in ascii.
  uint64_t needed = 0;
  for (const Element& e : h.elements) {
    uint64_t row = 0;
    for (const Property& p : e.props) {
      if (h.encoding == Encoding::kAscii) {
        row += 1;
      } else {
        row += scalar_size(p.is_list ? p.count_type : p.type);
      }
    }
    if (row == 0) continue;
    P3D_CHECK_INPUT(e.count <= (body_size - std::min<uint64_t>(needed, body_size)) / row, name,
                    ": element '", e.name, "' declares ", e.count, " rows of at least ", row,
                    " bytes, but only ", body_size, " body bytes exist in total (truncated body?)");
    needed += e.count * row;
  }

  Mesh mesh;
  BodyReader body(body_data, body_size, h.encoding, name);
  std::string last = "header";
  for (const Element& e : h.elements) {
    if (e.count > 0 && !e.props.empty()) last = e.name;
    if (&e == vertex) {
      read_vertices(e, body, &mesh, name);
    } else if (e.name == "face" && e.count > 0) {
      read_faces(e, body, vertex->count, &mesh, name);
    } else if (!e.props.empty()) {  // rows without properties occupy no bytes
      Where w;
      w.element = &e;
      for (uint64_t row = 0; row < e.count; ++row) {
        w.row = row;
        for (const Property& p : e.props) {
          w.prop = &p;
          if (p.is_list) {
            const double c = body.read(p.count_type, w);
            if (c < 0) body.fail(w, str_cat("negative list length ", c));
            body.skip(p.type, static_cast<uint64_t>(c), w);
          } else {
            body.read(p.type, w);
          }
        }
      }
    }
  }
  body.expect_end(last);
  mesh.validate(name);
  return mesh;
}

Mesh read_ply(const std::string& path) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  return decode_ply(bytes.data(), bytes.size(), path);
}

}  // namespace p3d::io
