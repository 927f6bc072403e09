// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "core/error.h"

namespace p3d::io {

/// Element types of the arrays the project reads and writes (numpy's names in comments).
enum class DType {
  kBool,     // |b1
  kUInt8,    // |u1
  kInt16,    // <i2
  kInt32,    // <i4
  kUInt32,   // <u4
  kInt64,    // <i8
  kFloat16,  // <f2 (stored as raw IEEE binary16 bits)
  kFloat32,  // <f4
  kFloat64,  // <f8
};

/// Bytes per element.
size_t dtype_size(DType dtype);
/// numpy-style name: "bool", "uint8", ..., "float64".
const char* dtype_name(DType dtype);

/// IEEE binary16 <-> binary32 conversion (round to nearest even; inf/nan preserved).
float half_to_float(uint16_t h);
uint16_t float_to_half(float f);

/// A dense n-dimensional array in row-major (C) order, with its element type.
/// `data` holds numel() * dtype_size(dtype) bytes in little-endian order.
/// Readers convert Fortran-order files to C order on load, so users never see strides.
struct NdArray {
  DType dtype = DType::kFloat32;
  std::vector<int64_t> shape;
  std::vector<uint8_t> data;

  NdArray() = default;
  /// Zero-filled array of the given type and shape.
  NdArray(DType dtype, std::vector<int64_t> shape);

  int64_t numel() const;
  int64_t dim() const { return static_cast<int64_t>(shape.size()); }
  /// "(240, 320, 2)"
  std::string shape_string() const;

  /// Typed access; throws InputError when T does not match dtype (uint16_t for float16).
  template <class T>
  T* ptr() {
    check_type<T>();
    return reinterpret_cast<T*>(data.data());
  }
  template <class T>
  const T* ptr() const {
    check_type<T>();
    return reinterpret_cast<const T*>(data.data());
  }

  /// Element i (flat index) converted to double, for any dtype.
  double value_as_double(int64_t i) const;
  /// A copy converted to `to` (float16 via half_to_float/float_to_half; bool as 0/1).
  NdArray cast(DType to) const;

 private:
  template <class T>
  void check_type() const;
};

template <class T>
constexpr DType dtype_of();
template <> constexpr DType dtype_of<bool>() { return DType::kBool; }
template <> constexpr DType dtype_of<uint8_t>() { return DType::kUInt8; }
template <> constexpr DType dtype_of<int16_t>() { return DType::kInt16; }
template <> constexpr DType dtype_of<int32_t>() { return DType::kInt32; }
template <> constexpr DType dtype_of<uint32_t>() { return DType::kUInt32; }
template <> constexpr DType dtype_of<int64_t>() { return DType::kInt64; }
template <> constexpr DType dtype_of<uint16_t>() { return DType::kFloat16; }
template <> constexpr DType dtype_of<float>() { return DType::kFloat32; }
template <> constexpr DType dtype_of<double>() { return DType::kFloat64; }

template <class T>
void NdArray::check_type() const {
  if (dtype_of<T>() != dtype)
    throw InputError(str_cat("array has dtype ", dtype_name(dtype), ", accessed as ",
                             dtype_name(dtype_of<T>())));
}

/// numpy's repr of a shape: "(240, 320, 2)", "(5,)", "()".
std::string shape_string(const std::vector<int64_t>& shape);

/// Throws InputError("<what>: expected shape (a, b), got (c, d)") unless shapes match.
void check_shape(const NdArray& a, const std::vector<int64_t>& expected, const std::string& what);

}  // namespace p3d::io
