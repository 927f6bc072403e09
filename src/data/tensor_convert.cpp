// SPDX-License-Identifier: MIT
#include "data/tensor_convert.h"

#include <sys/mman.h>

#include <cstdlib>
#include <memory>

#include "core/error.h"
#include "core/runtime.h"

namespace p3d::data {

torch::Tensor ndarray_to_tensor(io::NdArray&& array) {
  torch::ScalarType type;
  switch (array.dtype) {
    case io::DType::kBool: type = torch::kBool; break;
    case io::DType::kUInt8: type = torch::kUInt8; break;
    case io::DType::kInt16: type = torch::kInt16; break;
    case io::DType::kInt32: type = torch::kInt32; break;
    case io::DType::kUInt32: {
      // LibTorch 1.13 has no uint32: widen to int64 so that no value changes.
      array = array.cast(io::DType::kInt64);
      type = torch::kInt64;
      break;
    }
    case io::DType::kInt64: type = torch::kInt64; break;
    case io::DType::kFloat16: type = torch::kHalf; break;
    case io::DType::kFloat32: type = torch::kFloat32; break;
    case io::DType::kFloat64: type = torch::kFloat64; break;
    default: throw InputError("unsupported dtype");
  }
  auto holder = std::make_shared<io::NdArray>(std::move(array));
  std::vector<int64_t> shape = holder->shape;
  void* ptr = holder->data.data();
  return torch::from_blob(ptr, shape, [holder](void*) mutable { holder.reset(); },
                          torch::TensorOptions().dtype(type));
}

torch::Tensor empty_volume(const std::vector<int64_t>& shape, torch::ScalarType dtype) {
  constexpr size_t kHuge = size_t{2} << 20;
  int64_t numel = 1;
  for (int64_t s : shape) numel *= s;
  const size_t bytes = static_cast<size_t>(numel) * c10::elementSize(dtype);
  // The process's caching allocator keeps freed blocks of this size as huge-page mappings and
  // hands them to the next sample's volumes without new page faults (the trainers' case).
  if (bytes < kHuge || caching_tensor_allocator_installed()) return torch::empty(shape, dtype);
  const size_t rounded = (bytes + kHuge - 1) / kHuge * kHuge;
  void* ptr = nullptr;
  TORCH_CHECK(::posix_memalign(&ptr, kHuge, rounded) == 0, "cannot allocate ", rounded, " bytes");
  (void)::madvise(ptr, rounded, MADV_HUGEPAGE);  // advisory: without THP, ordinary pages
  return torch::from_blob(ptr, shape, [](void* p) { std::free(p); }, torch::TensorOptions().dtype(dtype));
}

io::NdArray tensor_to_ndarray(const torch::Tensor& tensor) {
  const torch::Tensor t = tensor.contiguous().cpu();
  io::DType dtype;
  switch (t.scalar_type()) {
    case torch::kBool: dtype = io::DType::kBool; break;
    case torch::kUInt8: dtype = io::DType::kUInt8; break;
    case torch::kInt16: dtype = io::DType::kInt16; break;
    case torch::kInt32: dtype = io::DType::kInt32; break;
    case torch::kInt64: dtype = io::DType::kInt64; break;
    case torch::kHalf: dtype = io::DType::kFloat16; break;
    case torch::kFloat32: dtype = io::DType::kFloat32; break;
    case torch::kFloat64: dtype = io::DType::kFloat64; break;
    default: throw InputError(str_cat("tensor dtype ", t.scalar_type(), " has no npy equivalent"));
  }
  io::NdArray out(dtype, t.sizes().vec());
  if (!out.data.empty()) std::memcpy(out.data.data(), t.data_ptr(), out.data.size());
  return out;
}

torch::Tensor normalize_rgb(const torch::Tensor& rgb_hwc_u8) {
  TORCH_CHECK(rgb_hwc_u8.dim() == 3 && rgb_hwc_u8.size(2) == 3 && rgb_hwc_u8.scalar_type() == torch::kUInt8,
              "normalize_rgb: expected [H, W, 3] uint8, got ", rgb_hwc_u8.sizes(), " ", rgb_hwc_u8.scalar_type());
  const auto mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const auto std = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  return (rgb_hwc_u8.permute({2, 0, 1}).to(torch::kFloat32) / 255.0f - mean) / std;
}

}  // namespace p3d::data
