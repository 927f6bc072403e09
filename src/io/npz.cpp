// SPDX-License-Identifier: MIT
#include "io/npz.h"

#include <deque>
#include <sstream>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/npy.h"

namespace p3d::io {

namespace {

constexpr const char* kSuffix = ".npy";
constexpr size_t kSuffixLen = 4;

bool has_suffix(const std::string& s) {
  return s.size() >= kSuffixLen && s.compare(s.size() - kSuffixLen, kSuffixLen, kSuffix) == 0;
}

std::string key_of(const std::string& member) {
  return has_suffix(member) ? member.substr(0, member.size() - kSuffixLen) : member;
}

NdArray decode_member(const ZipReader& zip, const std::string& member, std::vector<uint8_t> storage = {}) {
  ZipMemberStream stream = zip.open(member);
  const std::string where = str_cat(zip.archive_name(), ": member '", member, "'");
  NdArray arr = decode_npy_stream([&](uint8_t* dst, size_t n) { stream.read(dst, n); },
                                  stream.size(), where, std::move(storage));
  stream.finish();
  return arr;
}

void write_members(ZipWriter& zip, const std::vector<NpzMember>& members, bool compressed,
                   const std::string& where, int deflate_level = -1) {
  const ZipMethod method = compressed ? ZipMethod::kDeflated : ZipMethod::kStored;
  std::map<std::string, int> seen;
  // The zip writer reads the members' bytes in finish(): headers and converted copies live
  // until then (a deque keeps their addresses).
  std::deque<std::vector<uint8_t>> headers, converted;
  for (const NpzMember& m : members) {
    P3D_CHECK_INPUT(m.array != nullptr, where, ": key '", m.key, "' has no array");
    P3D_CHECK_INPUT(++seen[m.key] == 1, where, ": duplicate key '", m.key, "'");
    std::vector<uint8_t>& header = headers.emplace_back();
    try {
      header = npy_header_bytes(*m.array, m.fortran_order);
    } catch (const InputError& e) {
      throw InputError(str_cat(where, ": key '", m.key, "': ", e.what()));
    }
    const std::vector<uint8_t>& data = npy_data_bytes(*m.array, m.fortran_order, converted.emplace_back());
    zip.add(m.key + kSuffix, {ByteSpan{header.data(), header.size()}, ByteSpan{data.data(), data.size()}},
            method, deflate_level);
  }
  zip.finish();
}

std::vector<NpzMember> members_of(const std::map<std::string, NdArray>& arrays) {
  std::vector<NpzMember> members;
  members.reserve(arrays.size());
  for (const auto& [key, arr] : arrays) members.push_back({key, &arr, false});
  return members;
}

}  // namespace

NpzReader::NpzReader(const std::string& path) : zip_(path) {}

NpzReader::NpzReader(const uint8_t* data, size_t size, std::string name)
    : zip_(data, size, std::move(name)) {}

std::vector<std::string> NpzReader::keys() const {
  std::vector<std::string> out;
  for (const ZipEntry& e : zip_.entries()) out.push_back(key_of(e.name));
  return out;
}

std::string NpzReader::member_name(const std::string& key) const {
  if (zip_.contains(key)) return key;
  const std::string with_suffix = key + kSuffix;
  if (zip_.contains(with_suffix)) return with_suffix;
  return std::string();
}

bool NpzReader::contains(const std::string& key) const { return !member_name(key).empty(); }

NdArray NpzReader::read(const std::string& key, std::vector<uint8_t> storage) const {
  const std::string member = member_name(key);
  if (member.empty()) {
    std::ostringstream list;
    const std::vector<std::string> all = keys();
    for (size_t i = 0; i < all.size(); ++i) list << (i ? ", " : "") << all[i];
    throw InputError(str_cat(zip_.archive_name(), ": no array '", key, "' (available keys: ",
                             all.empty() ? std::string("none") : list.str(), ")"));
  }
  return decode_member(zip_, member, std::move(storage));
}

std::map<std::string, NdArray> NpzReader::read_all() const {
  std::map<std::string, NdArray> out;
  for (const ZipEntry& e : zip_.entries()) {
    const std::string key = key_of(e.name);
    P3D_CHECK_INPUT(out.count(key) == 0, zip_.archive_name(), ": members '", e.name,
                    "' and another both map to key '", key, "'");
    out.emplace(key, decode_member(zip_, e.name));
  }
  return out;
}

std::map<std::string, NdArray> read_npz(const std::string& path) {
  return NpzReader(path).read_all();
}

NdArray read_npz_array(const std::string& path, const std::string& key, std::vector<uint8_t> storage) {
  return NpzReader(path).read(key, std::move(storage));
}

std::map<std::string, NdArray> decode_npz(const uint8_t* data, size_t size,
                                          const std::string& name) {
  return NpzReader(data, size, name).read_all();
}

void write_npz(const std::string& path, const std::vector<NpzMember>& members, bool compressed,
               int deflate_level) {
  write_file_atomic(path, [&](std::ostream& out) {
    ZipWriter zip(out);
    write_members(zip, members, compressed, path, deflate_level);
  });
}

void write_npz(const std::string& path, const std::map<std::string, NdArray>& arrays,
               bool compressed) {
  write_npz(path, members_of(arrays), compressed);
}

std::vector<uint8_t> encode_npz(const std::vector<NpzMember>& members, bool compressed) {
  std::ostringstream out;
  {
    ZipWriter zip(out);
    write_members(zip, members, compressed, "encode_npz");
  }
  const std::string s = out.str();
  return std::vector<uint8_t>(s.begin(), s.end());
}

}  // namespace p3d::io
