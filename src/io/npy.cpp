// SPDX-License-Identifier: MIT
#include "io/npy.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <limits>

#include "core/atomic_file.h"
#include "core/error.h"

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "npy.cpp assumes a little-endian host (NdArray data is little-endian)"
#endif

namespace p3d::io {

namespace {

constexpr uint8_t kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
constexpr size_t kAlign = 64;             // numpy's ARRAY_ALIGN
constexpr size_t kGrowthAxisDigits = 21;  // numpy's GROWTH_AXIS_MAX_DIGITS
constexpr uint32_t kMaxHeaderLen = 1u << 20;
constexpr size_t kMaxDims = 64;

// ---- header dict parsing ---------------------------------------------------------------------

struct HeaderValue {
  enum Kind { kString, kBool, kTuple, kOther } kind = kOther;
  std::string text;  // string contents, or the raw source text for kOther
  bool flag = false;
  std::vector<int64_t> ints;
};

class HeaderParser {
 public:
  HeaderParser(const std::string& src, const std::string& name) : s_(src), name_(name) {}

  // Parses the dict; calls on_entry(key, value) for each entry.
  template <class F>
  void parse(F on_entry) {
    skip_ws();
    expect('{', "'{' at the start of the header dict");
    skip_ws();
    while (peek() != '}') {
      std::string key = parse_string("a quoted key");
      skip_ws();
      expect(':', str_cat("':' after key '", key, "'"));
      skip_ws();
      HeaderValue v = parse_value(key);
      on_entry(key, v);
      skip_ws();
      if (peek() == ',') {
        ++pos_;
        skip_ws();
      } else if (peek() != '}') {
        fail(str_cat("expected ',' or '}' after the value of '", key, "'"));
      }
    }
    ++pos_;
    skip_ws();
    if (pos_ != s_.size()) fail("unexpected text after the header dict");
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw InputError(str_cat(name_, ": malformed .npy header: ", what, " at column ", pos_));
  }
  char peek() const { return pos_ < s_.size() ? s_[pos_] : '\0'; }
  bool at_end() const { return pos_ >= s_.size(); }
  void skip_ws() {
    while (!at_end() && (s_[pos_] == ' ' || s_[pos_] == '\t' || s_[pos_] == '\n' ||
                         s_[pos_] == '\r'))
      ++pos_;
  }
  void expect(char c, const std::string& what) {
    if (peek() != c || at_end()) fail(str_cat("expected ", what));
    ++pos_;
  }
  std::string parse_string(const char* what) {
    const char q = peek();
    if (q != '\'' && q != '"') fail(str_cat("expected ", what));
    ++pos_;
    std::string out;
    while (true) {
      if (at_end()) fail("unterminated string");
      char c = s_[pos_++];
      if (c == q) break;
      if (c == '\\') {
        if (at_end()) fail("unterminated string");
        c = s_[pos_++];
      }
      out += c;
    }
    return out;
  }
  bool match_word(const char* w) {
    const size_t n = std::strlen(w);
    if (s_.compare(pos_, n, w) != 0) return false;
    const char next = pos_ + n < s_.size() ? s_[pos_ + n] : '\0';
    if (std::isalnum(static_cast<unsigned char>(next)) || next == '_') return false;
    pos_ += n;
    return true;
  }
  HeaderValue parse_value(const std::string& key) {
    HeaderValue v;
    const char c = peek();
    if (c == '\'' || c == '"') {
      v.kind = HeaderValue::kString;
      v.text = parse_string("a string");
    } else if (match_word("True")) {
      v.kind = HeaderValue::kBool;
      v.flag = true;
    } else if (match_word("False")) {
      v.kind = HeaderValue::kBool;
      v.flag = false;
    } else if (c == '(') {
      v.kind = HeaderValue::kTuple;
      parse_tuple(key, v.ints);
    } else if (c == '[' || c == '{') {
      const size_t start = pos_;
      skip_balanced();
      v.text = s_.substr(start, std::min<size_t>(pos_ - start, 80));
    } else {
      fail(str_cat("unsupported value for '", key, "'"));
    }
    return v;
  }
  // Skips a bracketed literal (a structured dtype's list of fields), honouring quotes.
  void skip_balanced() {
    size_t depth = 0;
    do {
      if (at_end()) fail("unbalanced brackets");
      const char c = s_[pos_];
      if (c == '\'' || c == '"') {
        parse_string("a string");
        continue;
      }
      if (c == '[' || c == '{' || c == '(') ++depth;
      if (c == ']' || c == '}' || c == ')') --depth;
      ++pos_;
    } while (depth > 0);
  }
  void parse_tuple(const std::string& key, std::vector<int64_t>& out) {
    ++pos_;  // '('
    skip_ws();
    bool need_comma = false;  // a one-element tuple needs its trailing comma: (3,) not (3)
    while (peek() != ')') {
      if (at_end()) fail(str_cat("unterminated tuple for '", key, "'"));
      bool negative = false;
      if (peek() == '-') {
        negative = true;
        ++pos_;
      }
      if (!std::isdigit(static_cast<unsigned char>(peek())))
        fail(str_cat("expected an integer in '", key, "'"));
      int64_t value = 0;
      while (std::isdigit(static_cast<unsigned char>(peek()))) {
        const int d = s_[pos_++] - '0';
        if (value > (std::numeric_limits<int64_t>::max() - d) / 10)
          fail(str_cat("integer too large in '", key, "'"));
        value = value * 10 + d;
      }
      if (peek() == 'L' || peek() == 'l') ++pos_;  // Python 2 long suffix
      if (negative)
        throw InputError(str_cat(name_, ": negative dimension -", value, " in '", key, "'"));
      if (out.size() >= kMaxDims)
        throw InputError(str_cat(name_, ": '", key, "' has more than ", kMaxDims,
                                 " dimensions"));
      out.push_back(value);
      skip_ws();
      if (peek() == ',') {
        ++pos_;
        skip_ws();
        need_comma = false;
      } else if (peek() == ')') {
        need_comma = out.size() == 1;
      } else {
        fail(str_cat("expected ',' or ')' in '", key, "'"));
      }
    }
    if (need_comma) fail(str_cat("'", key, "' is a parenthesised integer, not a tuple"));
    ++pos_;
  }

  const std::string& s_;
  const std::string& name_;
  size_t pos_ = 0;
};

struct DescrInfo {
  DType dtype;
  bool big_endian;
};

DescrInfo parse_descr(const std::string& descr, const std::string& name) {
  auto unsupported = [&]() {
    return InputError(str_cat(name, ": unsupported dtype descr '", descr,
                              "' (supported: |b1 |u1 <i2 <i4 <u4 <i8 <f2 <f4 <f8, also '>' and '=')"));
  };
  size_t p = 0;
  char order = '=';
  if (!descr.empty() && std::strchr("<>=|", descr[0]) != nullptr) order = descr[p++];
  if (descr.size() < p + 2) throw unsupported();
  const char kind = descr[p++];
  const std::string size_str = descr.substr(p);
  if (size_str != "1" && size_str != "2" && size_str != "4" && size_str != "8") throw unsupported();
  const int size = size_str[0] - '0';
  DType dtype;
  if (kind == 'b' && size == 1) dtype = DType::kBool;
  else if (kind == 'u' && size == 1) dtype = DType::kUInt8;
  else if (kind == 'u' && size == 4) dtype = DType::kUInt32;
  else if (kind == 'i' && size == 2) dtype = DType::kInt16;
  else if (kind == 'i' && size == 4) dtype = DType::kInt32;
  else if (kind == 'i' && size == 8) dtype = DType::kInt64;
  else if (kind == 'f' && size == 2) dtype = DType::kFloat16;
  else if (kind == 'f' && size == 4) dtype = DType::kFloat32;
  else if (kind == 'f' && size == 8) dtype = DType::kFloat64;
  else throw unsupported();
  if (order == '|' && size != 1)
    throw InputError(str_cat(name, ": dtype descr '", descr,
                             "': byte order '|' (not applicable) is only valid for 1-byte types"));
  return {dtype, order == '>' && size > 1};
}


// Product of the non-zero dimensions (so that NdArray::numel() can never overflow, whatever
// the order of the factors), or -1 when it exceeds int64.
int64_t checked_nonzero_product(const std::vector<int64_t>& shape) {
  int64_t p = 1;
  for (int64_t d : shape) {
    if (d == 0) continue;
    if (p > std::numeric_limits<int64_t>::max() / d) return -1;
    p *= d;
  }
  return p;
}

template <size_t E>
void byteswap_all(uint8_t* p, size_t count) {
  for (size_t i = 0; i < count; ++i, p += E) std::reverse(p, p + E);
}

void byteswap(uint8_t* p, size_t count, size_t elem) {
  switch (elem) {
    case 2: byteswap_all<2>(p, count); break;
    case 4: byteswap_all<4>(p, count); break;
    case 8: byteswap_all<8>(p, count); break;
    default: break;
  }
}

template <size_t E>
void reverse_axes_impl(const uint8_t* src, uint8_t* dst, const std::vector<int64_t>& shape) {
  const size_t n = shape.size();
  std::vector<int64_t> in_stride(n, 1);
  for (size_t j = n - 1; j > 0; --j) in_stride[j - 1] = in_stride[j] * shape[j];
  // Output axis k is input axis n-1-k.
  std::vector<int64_t> dims(n), stride(n), idx(n, 0);
  for (size_t k = 0; k < n; ++k) {
    dims[k] = shape[n - 1 - k];
    stride[k] = in_stride[n - 1 - k];
  }
  const int64_t inner = dims[n - 1];
  const size_t inner_step = static_cast<size_t>(stride[n - 1]) * E;
  const int64_t rows = in_stride[0] * shape[0] / inner;
  int64_t base = 0;
  for (int64_t r = 0; r < rows; ++r) {
    const uint8_t* s = src + static_cast<size_t>(base) * E;
    for (int64_t j = 0; j < inner; ++j, s += inner_step, dst += E) std::memcpy(dst, s, E);
    for (size_t k = n - 1; k-- > 0;) {
      base += stride[k];
      if (++idx[k] < dims[k]) break;
      base -= stride[k] * dims[k];
      idx[k] = 0;
    }
  }
}

std::string prelude_name(uint8_t major) { return major == 1 ? "2" : "4"; }

}  // namespace

namespace detail {
void resize_large_buffer(std::vector<uint8_t>& buf, size_t n) {
#ifdef MADV_HUGEPAGE
  constexpr uintptr_t kHuge = uintptr_t{2} << 20;
  if (n >= 2 * kHuge && buf.capacity() < n) {
    buf.clear();
    buf.shrink_to_fit();
    buf.reserve(n);
    const uintptr_t start = reinterpret_cast<uintptr_t>(buf.data());
    const uintptr_t begin = (start + kHuge - 1) & ~(kHuge - 1);
    const uintptr_t end = (start + n) & ~(kHuge - 1);
    // Advisory only: failure (e.g. THP disabled) just means ordinary pages.
    if (end > begin) (void)::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
  }
#endif
  buf.resize(n);
}

void read_into_buffer(std::vector<uint8_t>& buf, uint64_t n,
                      const std::function<void(uint8_t* dst, size_t n)>& read_exact,
                      uint64_t eager_limit) {
  P3D_CHECK_INPUT(n <= std::numeric_limits<size_t>::max() / 2, "buffer of ", n,
                  " bytes is too large");
  size_t have = 0;
  resize_large_buffer(buf, static_cast<size_t>(std::min(n, std::max<uint64_t>(eager_limit, 1))));
  while (true) {
    if (buf.size() > have) read_exact(buf.data() + have, buf.size() - have);
    have = buf.size();
    if (have == n) return;
    buf.resize(static_cast<size_t>(std::min<uint64_t>(n, uint64_t{have} * 2)));
  }
}

void reverse_axes(const uint8_t* src, uint8_t* dst, const std::vector<int64_t>& shape,
                  size_t elem) {
  for (int64_t d : shape)
    if (d == 0) return;
  if (shape.size() <= 1) {
    const int64_t n = shape.empty() ? 1 : shape[0];
    std::memcpy(dst, src, static_cast<size_t>(n) * elem);
    return;
  }
  switch (elem) {
    case 1: reverse_axes_impl<1>(src, dst, shape); break;
    case 2: reverse_axes_impl<2>(src, dst, shape); break;
    case 4: reverse_axes_impl<4>(src, dst, shape); break;
    case 8: reverse_axes_impl<8>(src, dst, shape); break;
    default: throw InputError(str_cat("reverse_axes: unsupported element size ", elem));
  }
}
}  // namespace detail

const char* npy_descr(DType dtype) {
  switch (dtype) {
    case DType::kBool: return "|b1";
    case DType::kUInt8: return "|u1";
    case DType::kInt16: return "<i2";
    case DType::kInt32: return "<i4";
    case DType::kUInt32: return "<u4";
    case DType::kInt64: return "<i8";
    case DType::kFloat16: return "<f2";
    case DType::kFloat32: return "<f4";
    case DType::kFloat64: return "<f8";
  }
  return "?";
}

std::vector<uint8_t> BufferPool::take(size_t bytes) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (free_.empty()) return {};
  size_t best = 0;
  for (size_t i = 1; i < free_.size(); ++i) {
    const size_t b = free_[best].capacity(), c = free_[i].capacity();
    const bool fits = c >= bytes, best_fits = b >= bytes;
    if ((fits && (!best_fits || c < b)) || (!fits && !best_fits && c > b)) best = i;
  }
  std::vector<uint8_t> out = std::move(free_[best]);
  free_.erase(free_.begin() + static_cast<std::ptrdiff_t>(best));
  return out;
}

void BufferPool::give(std::vector<uint8_t>&& buffer) {
  if (buffer.capacity() == 0 || max_buffers_ == 0) return;
  std::lock_guard<std::mutex> lock(mutex_);
  free_.push_back(std::move(buffer));
  if (free_.size() > max_buffers_) {
    const auto least = std::min_element(free_.begin(), free_.end(),
                                        [](const auto& a, const auto& b) { return a.capacity() < b.capacity(); });
    free_.erase(least);
  }
}

size_t BufferPool::kept() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return free_.size();
}

NdArray decode_npy_stream(const std::function<void(uint8_t* dst, size_t n)>& read_exact,
                          uint64_t total_size, const std::string& name, std::vector<uint8_t> storage) {
  P3D_CHECK_INPUT(total_size >= 10, name, ": not a .npy file (", total_size,
                  " bytes, too short for the magic and header length)");
  uint8_t pre[12];
  read_exact(pre, 8);
  P3D_CHECK_INPUT(std::memcmp(pre, kMagic, sizeof(kMagic)) == 0, name,
                  ": not a .npy file (bad magic)");
  const uint8_t major = pre[6], minor = pre[7];
  P3D_CHECK_INPUT(minor == 0 && (major == 1 || major == 2 || major == 3), name,
                  ": unsupported .npy format version ", int(major), ".", int(minor));
  const size_t len_bytes = major == 1 ? 2 : 4;
  const uint64_t prelude = 8 + len_bytes;
  P3D_CHECK_INPUT(total_size >= prelude, name, ": truncated .npy file (", total_size,
                  " bytes, the ", prelude_name(major), "-byte header length is missing)");
  read_exact(pre + 8, len_bytes);
  const uint32_t header_len =
      major == 1 ? static_cast<uint32_t>(pre[8] | (pre[9] << 8))
                 : static_cast<uint32_t>(pre[8]) | (static_cast<uint32_t>(pre[9]) << 8) |
                       (static_cast<uint32_t>(pre[10]) << 16) |
                       (static_cast<uint32_t>(pre[11]) << 24);
  P3D_CHECK_INPUT(header_len <= kMaxHeaderLen, name, ": header length ", header_len,
                  " exceeds the limit of ", kMaxHeaderLen, " bytes");
  P3D_CHECK_INPUT(header_len <= total_size - prelude, name, ": truncated .npy file (header length ",
                  header_len, ", but only ", total_size - prelude, " bytes follow)");
  std::string header(header_len, '\0');
  if (header_len) read_exact(reinterpret_cast<uint8_t*>(&header[0]), header_len);

  bool has_descr = false, has_order = false, has_shape = false;
  std::string descr;
  bool fortran = false;
  std::vector<int64_t> shape;
  HeaderParser(header, name).parse([&](const std::string& key, const HeaderValue& v) {
    if (key == "descr") {
      if (v.kind == HeaderValue::kOther)
        throw InputError(str_cat(name, ": unsupported dtype descr ", v.text,
                                 " (structured dtypes are not supported)"));
      P3D_CHECK_INPUT(v.kind == HeaderValue::kString, name,
                      ": header field 'descr' must be a string");
      descr = v.text;
      has_descr = true;
    } else if (key == "fortran_order") {
      P3D_CHECK_INPUT(v.kind == HeaderValue::kBool, name,
                      ": header field 'fortran_order' must be True or False");
      fortran = v.flag;
      has_order = true;
    } else if (key == "shape") {
      P3D_CHECK_INPUT(v.kind == HeaderValue::kTuple, name,
                      ": header field 'shape' must be a tuple of integers");
      shape = v.ints;
      has_shape = true;
    } else {
      throw InputError(str_cat(name, ": unexpected key '", key, "' in the .npy header"));
    }
  });
  P3D_CHECK_INPUT(has_descr, name, ": .npy header has no 'descr' key");
  P3D_CHECK_INPUT(has_order, name, ": .npy header has no 'fortran_order' key");
  P3D_CHECK_INPUT(has_shape, name, ": .npy header has no 'shape' key");
  const DescrInfo info = parse_descr(descr, name);
  const size_t elem = dtype_size(info.dtype);

  const uint64_t available = total_size - prelude - header_len;
  const int64_t nonzero = checked_nonzero_product(shape);
  P3D_CHECK_INPUT(nonzero >= 0, name, ": shape ", shape_string(shape), " is too large");
  const bool empty = std::find(shape.begin(), shape.end(), 0) != shape.end();
  const uint64_t numel = empty ? 0 : static_cast<uint64_t>(nonzero);
  P3D_CHECK_INPUT(numel <= available / elem && numel * elem == available, name,
                  ": data size mismatch: shape ", shape_string(shape), " of '", descr, "' needs ",
                  numel <= std::numeric_limits<uint64_t>::max() / elem
                      ? str_cat(numel * elem, " bytes")
                      : std::string("more than 2^64 bytes"),
                  ", the file holds ", available, " bytes of data");

  NdArray arr;
  arr.dtype = info.dtype;
  arr.shape = shape;
  arr.data = std::move(storage);
  detail::read_into_buffer(arr.data, available, read_exact);
  if (info.big_endian) byteswap(arr.data.data(), static_cast<size_t>(numel), elem);
  if (fortran && shape.size() > 1 && numel > 0) {
    // Fortran-order data of shape S is the C-order layout of reversed(S).
    std::vector<int64_t> reversed(shape.rbegin(), shape.rend());
    std::vector<uint8_t> c_order;
    detail::resize_large_buffer(c_order, arr.data.size());
    detail::reverse_axes(arr.data.data(), c_order.data(), reversed, elem);
    arr.data.swap(c_order);
  }
  if (info.dtype == DType::kBool) {
    for (uint8_t& b : arr.data) b = b != 0;
  }
  return arr;
}

NdArray decode_npy(const uint8_t* data, size_t size, const std::string& name) {
  size_t pos = 0;
  return decode_npy_stream(
      [&](uint8_t* dst, size_t n) {
        P3D_CHECK_INPUT(n <= size - pos, name, ": truncated .npy data");
        std::memcpy(dst, data + pos, n);
        pos += n;
      },
      size, name);
}

NdArray read_npy(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    P3D_CHECK_INPUT(err != ENOENT, path, ": file not found");
    throw InputError(str_cat(path, ": cannot open: ", std::strerror(err)));
  }
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  struct stat st {};
  P3D_CHECK_INPUT(::fstat(fd, &st) == 0, path, ": cannot stat: ", std::strerror(errno));
  P3D_CHECK_INPUT(!S_ISDIR(st.st_mode), path, ": is a directory, expected a .npy file");
  P3D_CHECK_INPUT(st.st_size >= 0, path, ": cannot determine size");
  uint64_t pos = 0;
  return decode_npy_stream(
      [&](uint8_t* dst, size_t n) {
        size_t done = 0;
        while (done < n) {
          const ssize_t got = ::pread(fd, dst + done, n - done, static_cast<off_t>(pos + done));
          if (got < 0 && errno == EINTR) continue;
          P3D_CHECK_INPUT(got >= 0, path, ": read error: ", std::strerror(errno));
          P3D_CHECK_INPUT(got > 0, path, ": unexpected end of file");
          done += static_cast<size_t>(got);
        }
        pos += n;
      },
      static_cast<uint64_t>(st.st_size), path);
}

namespace {
void check_array(const NdArray& arr, const char* what) {
  for (int64_t d : arr.shape)
    P3D_CHECK_INPUT(d >= 0, what, ": negative dimension in shape ", shape_string(arr.shape));
  const int64_t nonzero = checked_nonzero_product(arr.shape);
  P3D_CHECK_INPUT(nonzero >= 0, what, ": shape ", shape_string(arr.shape), " is too large");
  const bool empty = std::find(arr.shape.begin(), arr.shape.end(), 0) != arr.shape.end();
  const uint64_t numel = empty ? 0 : static_cast<uint64_t>(nonzero);
  const size_t elem = dtype_size(arr.dtype);
  P3D_CHECK_INPUT(numel <= std::numeric_limits<uint64_t>::max() / elem &&
                      numel * elem == arr.data.size(),
                  what, ": array data has ", arr.data.size(), " bytes, shape ",
                  shape_string(arr.shape), " of ", dtype_name(arr.dtype), " needs ", numel,
                  " elements");
}
}  // namespace

std::vector<uint8_t> npy_header_bytes(const NdArray& arr, bool fortran_order) {
  check_array(arr, "npy header");
  std::string dict = str_cat("{'descr': '", npy_descr(arr.dtype),
                             "', 'fortran_order': ", fortran_order ? "True" : "False",
                             ", 'shape': ", shape_string(arr.shape), ", }");
  // numpy leaves room to grow the (first, or last for Fortran) axis in place.
  if (!arr.shape.empty()) {
    const size_t digits =
        std::to_string(fortran_order ? arr.shape.back() : arr.shape.front()).size();
    if (digits < kGrowthAxisDigits) dict.append(kGrowthAxisDigits - digits, ' ');
  }
  const size_t hlen = dict.size() + 1;  // + '\n'
  uint8_t major = 1;
  size_t prefix = 10;
  size_t pad = kAlign - (prefix + hlen) % kAlign;
  if (hlen + pad > 0xffff) {
    major = 2;
    prefix = 12;
    pad = kAlign - (prefix + hlen) % kAlign;
  }
  const uint64_t total = hlen + pad;
  std::vector<uint8_t> out(kMagic, kMagic + sizeof(kMagic));
  out.push_back(major);
  out.push_back(0);
  for (size_t i = 0; i < prefix - 8; ++i) out.push_back(static_cast<uint8_t>(total >> (8 * i)));
  out.insert(out.end(), dict.begin(), dict.end());
  out.insert(out.end(), pad, ' ');
  out.push_back('\n');
  return out;
}

const std::vector<uint8_t>& npy_data_bytes(const NdArray& arr, bool fortran_order,
                                           std::vector<uint8_t>& storage) {
  check_array(arr, "npy data");
  if (!fortran_order || arr.shape.size() <= 1) return arr.data;
  storage.resize(arr.data.size());
  detail::reverse_axes(arr.data.data(), storage.data(), arr.shape, dtype_size(arr.dtype));
  return storage;
}

std::vector<uint8_t> encode_npy(const NdArray& arr, bool fortran_order) {
  std::vector<uint8_t> out = npy_header_bytes(arr, fortran_order);
  std::vector<uint8_t> storage;
  const std::vector<uint8_t>& data = npy_data_bytes(arr, fortran_order, storage);
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

void write_npy(const std::string& path, const NdArray& arr, bool fortran_order) {
  const std::vector<uint8_t> header = npy_header_bytes(arr, fortran_order);
  std::vector<uint8_t> storage;
  const std::vector<uint8_t>& data = npy_data_bytes(arr, fortran_order, storage);
  write_file_atomic(path, [&](std::ostream& out) {
    out.write(reinterpret_cast<const char*>(header.data()),
              static_cast<std::streamsize>(header.size()));
    out.write(reinterpret_cast<const char*>(data.data()), static_cast<std::streamsize>(data.size()));
  });
}

}  // namespace p3d::io
