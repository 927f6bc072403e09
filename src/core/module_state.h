// SPDX-License-Identifier: MIT
// Reading and writing a LibTorch module's parameters and buffers by name, with the stored dtype
// chosen (float16 model files) and errors naming the file and the tensor. torch::nn::Module::load
// would re-point each parameter at the stored tensor (float16 would stay float16), so tensors are
// read and copied into the module's own here.
#pragma once

#include <torch/nn/module.h>
#include <torch/serialize/archive.h>

#include <string>
#include <vector>

namespace p3d {

/// Writes every parameter and buffer of `module` (recursively, one sub-archive per child),
/// floating-point tensors as `weights` (kFloat or kHalf).
void write_module_state(const torch::nn::Module& module, torch::serialize::OutputArchive& archive,
                        torch::Dtype weights = torch::kFloat);
/// Copies every stored tensor into the module's own (converting float16 to the module's dtype).
/// Throws InputError naming `path` and the tensor (`prefix` + name) when one is missing or of
/// another shape or kind. Child modules named in `may_be_absent` (`prefix` + dotted name) may be
/// missing from the archive: they keep their tensors, and the names of those missing are returned.
std::vector<std::string> read_module_state(torch::nn::Module& module, torch::serialize::InputArchive& archive,
                                           const std::string& path, const std::string& prefix = "",
                                           const std::vector<std::string>& may_be_absent = {});

/// While one lives (on this thread), the project's modules skip the random initialisation of their
/// parameters (normal draws for ~18M weights cost ~0.15 s): for modules whose every tensor is then
/// read from a file (read_module_state requires each to be there). LibTorch's own layers still
/// initialise themselves.
class SkipParameterInit {
 public:
  SkipParameterInit();
  ~SkipParameterInit();
  SkipParameterInit(const SkipParameterInit&) = delete;
  SkipParameterInit& operator=(const SkipParameterInit&) = delete;
  /// Whether a SkipParameterInit lives on this thread.
  static bool active();

 private:
  bool previous_;
};

/// Copies every parameter and buffer of `from` into `to`'s tensor of the same name, converting
/// the dtype (e.g. a float32 copy of a model trained in float64, for inference).
void copy_module_state(const torch::nn::Module& from, torch::nn::Module& to);

/// `model` when its parameters are float32, else a float32 model built from its options with its
/// weights (inference of a model trained in float64). Holder: a TORCH_MODULE holder whose Impl is
/// built from its `options` member.
template <class Holder>
Holder float32_copy(const Holder& model) {
  const auto params = model->parameters();
  if (params.empty() || params.front().scalar_type() == torch::kFloat) return model;
  Holder copy(model->options);
  copy_module_state(*model, *copy);
  return copy;
}

/// Opens a LibTorch archive; InputError naming `path` when it is missing or not an archive.
torch::serialize::InputArchive open_archive(const std::string& path);
/// The same from a file's bytes already in memory (`name` for the errors).
torch::serialize::InputArchive open_archive_bytes(const std::string& bytes, const std::string& name);

}  // namespace p3d
