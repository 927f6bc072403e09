// SPDX-License-Identifier: MIT
#include "core/module_state.h"

#include <algorithm>
#include <filesystem>

#include "core/error.h"

namespace p3d {

void write_module_state(const torch::nn::Module& module, torch::serialize::OutputArchive& archive,
                        torch::Dtype weights) {
  const auto stored = [&](const torch::Tensor& t) { return t.is_floating_point() ? t.to(weights) : t; };
  for (const auto& p : module.named_parameters(/*recurse=*/false)) archive.write(p.key(), stored(p.value()));
  for (const auto& b : module.named_buffers(/*recurse=*/false)) archive.write(b.key(), stored(b.value()), /*is_buffer=*/true);
  for (const auto& c : module.named_children()) {
    torch::serialize::OutputArchive child(archive.compilation_unit());
    write_module_state(*c.value(), child, weights);
    archive.write(c.key(), child);
  }
}

std::vector<std::string> read_module_state(torch::nn::Module& module, torch::serialize::InputArchive& archive,
                                           const std::string& path, const std::string& prefix,
                                           const std::vector<std::string>& may_be_absent) {
  torch::NoGradGuard no_grad;
  const auto read_into = [&](const std::string& key, torch::Tensor& target, bool is_buffer) {
    torch::Tensor t;
    P3D_CHECK_INPUT(archive.try_read(key, t, is_buffer), path, ": no tensor ", prefix, key,
                    " (the file does not hold this model's weights)");
    P3D_CHECK_INPUT(t.sizes() == target.sizes(), path, ": tensor ", prefix, key, " has shape ", t.sizes(),
                    ", the stored config builds ", target.sizes());
    P3D_CHECK_INPUT(t.is_floating_point() == target.is_floating_point(), path, ": tensor ", prefix, key,
                    " has dtype ", t.scalar_type(), ", expected ", target.scalar_type());
    target.copy_(t);
  };
  for (auto& p : module.named_parameters(/*recurse=*/false)) read_into(p.key(), p.value(), false);
  for (auto& b : module.named_buffers(/*recurse=*/false)) read_into(b.key(), b.value(), true);
  std::vector<std::string> absent;
  for (const auto& c : module.named_children()) {
    const std::string name = prefix + c.key();
    torch::serialize::InputArchive child;
    if (!archive.try_read(c.key(), child)) {
      P3D_CHECK_INPUT(std::find(may_be_absent.begin(), may_be_absent.end(), name) != may_be_absent.end(), path,
                      ": no module ", name, " (the file does not hold this model's weights)");
      absent.push_back(name);
      continue;
    }
    for (auto& a : read_module_state(*c.value(), child, path, name + ".", may_be_absent)) absent.push_back(std::move(a));
  }
  return absent;
}

torch::serialize::InputArchive open_archive(const std::string& path) {
  P3D_CHECK_INPUT(std::filesystem::is_regular_file(path), path, ": no such model file");
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
  } catch (const c10::Error& e) {
    throw InputError(path + ": not a LibTorch archive (" + std::string(e.what_without_backtrace()).substr(0, 200) + ")");
  }
  return archive;
}

namespace {
thread_local bool skip_parameter_init = false;
}  // namespace

SkipParameterInit::SkipParameterInit() : previous_(skip_parameter_init) { skip_parameter_init = true; }
SkipParameterInit::~SkipParameterInit() { skip_parameter_init = previous_; }
bool SkipParameterInit::active() { return skip_parameter_init; }

void copy_module_state(const torch::nn::Module& from, torch::nn::Module& to) {
  torch::NoGradGuard no_grad;
  auto params = to.named_parameters(), buffers = to.named_buffers();
  for (const auto& p : from.named_parameters()) params[p.key()].copy_(p.value());
  for (const auto& b : from.named_buffers()) buffers[b.key()].copy_(b.value());
}

torch::serialize::InputArchive open_archive_bytes(const std::string& bytes, const std::string& name) {
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(bytes.data(), bytes.size());
  } catch (const c10::Error& e) {
    throw InputError(name + ": not a LibTorch archive (" + std::string(e.what_without_backtrace()).substr(0, 200) + ")");
  }
  return archive;
}

}  // namespace p3d
