// SPDX-License-Identifier: MIT
#pragma once

#include <cstddef>

namespace p3d {

/// Process-wide settings for tensor work; call once at the start of main(), before the first
/// tensor is made (the CLI and the benchmarks do). Each setting is measured on the 2-CPU VM
/// this project is developed on (see runtime.cpp for the numbers):
///
/// - LibTorch's CPU allocator becomes the project's one caching allocator: freed buffers of
///   >= 64 KiB are kept (at most 2 GiB) and handed to the next request they fit (best fit, at
///   most 1.5x the request), so that steady-state inference and training make (almost) no page
///   faults; buffers of >= 4 MiB (the sparse engine's kernel maps, hash tables and features) are
///   2 MiB-aligned mappings advised for transparent huge pages. malloc is told never to trim its
///   heap and to serve blocks up to 32 MiB from it, for the same reason. Without this call
///   tensors come from LibTorch's own allocator: the same results, slower.
/// - LibTorch intra-op threads: `threads` > 0 sets them; otherwise P3D_THREADS (a number) when
///   set, else OMP_NUM_THREADS when set (LibTorch reads it), else all CPUs this process may run
///   on when OMP_WAIT_POLICY=PASSIVE is in the environment, and 1 thread without it: OpenMP's
///   default policy lets idle workers spin, which on a loaded 2-CPU machine made 2 threads 3-5x
///   slower than 1. (LibTorch 1.13 alone would take 1 here too: it counts physical cores through
///   cpuinfo, which reports 1 on this VM's 2 CPUs.)
void configure_tensor_runtime(int threads = 0);

/// Whether configure_tensor_runtime has installed the caching allocator (LibTorch's CPU
/// allocator is the project's).
bool caching_tensor_allocator_installed();

/// LibTorch's intra-op thread count.
int tensor_threads();

/// Bytes of freed tensor buffers the caching allocator currently keeps (0 before
/// configure_tensor_runtime or when nothing was freed).
size_t cached_tensor_bytes();

/// Returns every kept buffer to the system.
void release_cached_tensor_memory();

}  // namespace p3d
