# SPDX-License-Identifier: MIT
cmake_minimum_required(VERSION 3.18)
project(panoptic3d VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(P3D_BUILD_TESTS "Build the GoogleTest suite" ON)
option(P3D_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(P3D_FUZZ "Build only the libFuzzer targets of the file readers (needs clang)" OFF)

find_package(ZLIB REQUIRED)
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
find_package(tinyobjloader REQUIRED)
find_package(PkgConfig REQUIRED)
# pkg-config rather than OpenEXRConfig.cmake: Debian's Imath CMake files reference a Python
# module that is not installed and warn on every configure.
pkg_check_modules(OPENEXR REQUIRED IMPORTED_TARGET OpenEXR)
# pkg-config for libzip too: Debian's libzip-targets.cmake requires the zipcmp/zipmerge/ziptool
# programs of the separate libzip-tools package and fails the configure without them.
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)
# libexif: the orientation tag of photos (io::read_photo_rgb8)
pkg_check_modules(LIBEXIF REQUIRED IMPORTED_TARGET libexif)

# The file readers and what they need: the fuzz build compiles only these (no LibTorch).
file(GLOB P3D_BASE_SOURCES CONFIGURE_DEPENDS
  ${CMAKE_SOURCE_DIR}/src/core/atomic_file.cpp
  ${CMAKE_SOURCE_DIR}/src/io/*.cpp)

include(GNUInstallDirs)
function(p3d_base_link target)
  target_include_directories(${target} PUBLIC $<BUILD_INTERFACE:${CMAKE_SOURCE_DIR}/src>
                                              $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/panoptic3d>)
  target_link_libraries(${target} PUBLIC ZLIB::ZLIB PNG::PNG JPEG::JPEG PkgConfig::OPENEXR PkgConfig::LIBZIP PkgConfig::LIBEXIF
                        tinyobjloader::tinyobjloader)
  target_compile_definitions(${target} PUBLIC P3D_VERSION="${PROJECT_VERSION}")
endfunction()

if(P3D_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "P3D_FUZZ needs clang: configure with -DCMAKE_CXX_COMPILER=clang++")
  endif()
  set(P3D_SAN -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -g -O1)
  add_library(p3d_fuzzbase STATIC ${P3D_BASE_SOURCES})
  p3d_base_link(p3d_fuzzbase)
  target_compile_options(p3d_fuzzbase PRIVATE ${P3D_SAN})
  file(GLOB P3D_FUZZERS CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/fuzz/fuzz_*.cpp)
  foreach(src ${P3D_FUZZERS})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_compile_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -g -O1)
    target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_libraries(${name} PRIVATE p3d_fuzzbase)
  endforeach()
  return()
endif()

find_package(Torch REQUIRED)
find_package(nlohmann_json 3.9 REQUIRED)
find_package(CLI11 REQUIRED)

file(GLOB_RECURSE P3D_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/*.cpp)
list(FILTER P3D_SOURCES EXCLUDE REGEX ".*/src/cli/.*")
# Subcommands register themselves statically: they are compiled into the executable.
file(GLOB P3D_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/cli/*.cpp)

# The browser pages' assets (three.js and uPlot from viewer/node_modules, installed by
# scripts/setup.sh with npm ci) are embedded into the library as strings.
set(P3D_WEB ${CMAKE_SOURCE_DIR}/viewer)
set(P3D_THREE_JS ${P3D_WEB}/node_modules/three/build/three.module.min.js)
set(P3D_UPLOT_JS ${P3D_WEB}/node_modules/uplot/dist/uPlot.iife.min.js)
set(P3D_UPLOT_CSS ${P3D_WEB}/node_modules/uplot/dist/uPlot.min.css)
foreach(lib P3D_THREE_JS P3D_UPLOT_JS)
  if(NOT EXISTS ${${lib}})
    message(WARNING "${${lib}} is missing: `panoptic3d view` / `report` will say they are unavailable. Run scripts/setup.sh (npm ci in viewer/).")
  endif()
endforeach()
function(p3d_embed out namespace flag)
  set(assets "")
  set(inputs ${CMAKE_SOURCE_DIR}/cmake/embed_assets.cmake)
  foreach(pair ${ARGN})
    string(REGEX REPLACE "^[^=]*=" "" path "${pair}")
    if(EXISTS ${path})
      list(APPEND inputs ${path})
    endif()
    string(APPEND assets "|${pair}")
  endforeach()
  string(SUBSTRING "${assets}" 1 -1 assets)
  add_custom_command(OUTPUT ${out}
    COMMAND ${CMAKE_COMMAND} -DOUT=${out} -DNAMESPACE=${namespace} -DFLAG=${flag} "-DASSETS=${assets}"
            -P ${CMAKE_SOURCE_DIR}/cmake/embed_assets.cmake
    DEPENDS ${inputs}
    COMMENT "Embedding ${flag}"
    VERBATIM)
endfunction()
set(P3D_VIEWER_ASSETS ${CMAKE_BINARY_DIR}/generated/viewer_assets.cpp)
p3d_embed(${P3D_VIEWER_ASSETS} p3d::viewer kViewerAssetsEmbedded
  kViewerTemplate=${P3D_WEB}/viewer.html kViewerApp=${P3D_WEB}/viewer.js kThreeModuleSource=${P3D_THREE_JS})
set(P3D_REPORT_ASSETS ${CMAKE_BINARY_DIR}/generated/report_assets.cpp)
p3d_embed(${P3D_REPORT_ASSETS} p3d::train kReportAssetsEmbedded
  kReportTemplate=${P3D_WEB}/report.html kReportApp=${P3D_WEB}/report.js kUplotSource=${P3D_UPLOT_JS}
  kUplotStyle=${P3D_UPLOT_CSS})

# The SIMD kernels of the sparse convolution: one source that Google Highway compiles for every
# instruction set it targets on this architecture (AVX-512, AVX2, SSE4, NEON, scalar), picked at
# run time (sparse/conv_kernels.h). An object library of their own, so that Highway's
# definitions reach that file only and LibTorch stays out of it.
find_package(hwy REQUIRED)
set(P3D_KERNEL_SOURCES ${CMAKE_SOURCE_DIR}/src/sparse/conv_kernels.cpp
                       ${CMAKE_SOURCE_DIR}/src/sparse/conv_kernels_bf16.cpp)
list(REMOVE_ITEM P3D_SOURCES ${P3D_KERNEL_SOURCES})
add_library(p3d_conv_kernels OBJECT ${P3D_KERNEL_SOURCES})
target_include_directories(p3d_conv_kernels PRIVATE ${CMAKE_SOURCE_DIR}/src)
target_link_libraries(p3d_conv_kernels PRIVATE hwy::hwy)
target_compile_options(p3d_conv_kernels PRIVATE -Wall -Wextra)

# Data-parallel training on LibTorch's c10d with Gloo (src/train/distributed.cpp, the only file
# that sees their headers; the Gloo headers come from libgloo-dev, in the default include path,
# the symbols from libtorch_cpu and libgloo).
find_library(P3D_GLOO_LIBRARY gloo REQUIRED)
find_path(P3D_GLOO_INCLUDE gloo/algorithm.h REQUIRED)
set_source_files_properties(${CMAKE_SOURCE_DIR}/src/train/distributed.cpp PROPERTIES COMPILE_DEFINITIONS USE_C10D_GLOO)

# Intel Embree 3: the ray casts of the synthetic generator's path tracer (src/synth/path_tracer.cpp).
find_package(embree 3 REQUIRED)

add_library(panoptic3d_lib STATIC ${P3D_SOURCES} ${P3D_VIEWER_ASSETS} ${P3D_REPORT_ASSETS} $<TARGET_OBJECTS:p3d_conv_kernels>)
p3d_base_link(panoptic3d_lib)
target_link_libraries(panoptic3d_lib PUBLIC ${TORCH_LIBRARIES} nlohmann_json::nlohmann_json ${CMAKE_DL_LIBS}
                      PRIVATE ${P3D_GLOO_LIBRARY} embree)
# Link-only: libhwy for whoever links the library, none of its compile flags on the sources.
target_link_libraries(panoptic3d_lib INTERFACE $<LINK_ONLY:hwy::hwy>)
target_compile_options(panoptic3d_lib PRIVATE -Wall -Wextra)
# The source tree's configs/ and models/ (core/resources.h: an installed program reads
# <prefix>/share/panoptic3d instead); programs built against an installation do not see it.
target_compile_definitions(panoptic3d_lib PUBLIC $<BUILD_INTERFACE:P3D_SOURCE_DIR="${CMAKE_SOURCE_DIR}">)
set_target_properties(panoptic3d_lib PROPERTIES EXPORT_NAME panoptic3d)

add_executable(panoptic3d ${P3D_CLI_SOURCES})
target_link_libraries(panoptic3d PRIVATE panoptic3d_lib CLI11::CLI11)

# `cmake --install build --prefix P`: the program, the library with its headers and a CMake
# package (find_package(Panoptic3D) -> Panoptic3D::panoptic3d, see examples/embed), and the
# configs and shipped models under P/share/panoptic3d, where the installed program finds them.
include(CMakePackageConfigHelpers)
set(P3D_INSTALL_CMAKEDIR ${CMAKE_INSTALL_LIBDIR}/cmake/Panoptic3D)
set(P3D_INSTALL_DATADIR ${CMAKE_INSTALL_DATADIR}/panoptic3d)
install(TARGETS panoptic3d RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS panoptic3d_lib EXPORT Panoptic3DTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY ${CMAKE_SOURCE_DIR}/src/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/panoptic3d
        FILES_MATCHING PATTERN "*.h" PATTERN "cli" EXCLUDE)
install(DIRECTORY ${CMAKE_SOURCE_DIR}/configs DESTINATION ${P3D_INSTALL_DATADIR})
install(FILES ${CMAKE_SOURCE_DIR}/models/model2d_cpu.pt ${CMAKE_SOURCE_DIR}/models/panoptic_cpu.pt
              ${CMAKE_SOURCE_DIR}/models/panoptic_cpu_ic.pt
        DESTINATION ${P3D_INSTALL_DATADIR}/models OPTIONAL)
install(EXPORT Panoptic3DTargets NAMESPACE Panoptic3D:: DESTINATION ${P3D_INSTALL_CMAKEDIR})
configure_package_config_file(${CMAKE_SOURCE_DIR}/cmake/Panoptic3DConfig.cmake.in
  ${CMAKE_BINARY_DIR}/Panoptic3DConfig.cmake INSTALL_DESTINATION ${P3D_INSTALL_CMAKEDIR}
  PATH_VARS P3D_INSTALL_DATADIR)
write_basic_package_version_file(${CMAKE_BINARY_DIR}/Panoptic3DConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_BINARY_DIR}/Panoptic3DConfig.cmake ${CMAKE_BINARY_DIR}/Panoptic3DConfigVersion.cmake
        DESTINATION ${P3D_INSTALL_CMAKEDIR})

# The generic reference BLAS makes every GEMM ~30x slower: say so at configure time.
get_filename_component(P3D_BLAS_REAL /usr/lib/x86_64-linux-gnu/libblas.so.3 REALPATH)
if(NOT P3D_BLAS_REAL MATCHES "openblas")
  message(WARNING "libblas.so.3 resolves to ${P3D_BLAS_REAL}, not OpenBLAS: LibTorch GEMMs will be ~30x slower. Run scripts/setup.sh (installs libopenblas0-pthread).")
endif()

if(P3D_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  file(GLOB P3D_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/*.cpp)
  add_executable(panoptic3d_tests ${P3D_TEST_SOURCES})
  target_link_libraries(panoptic3d_tests PRIVATE panoptic3d_lib GTest::gtest GTest::gtest_main)
  target_compile_definitions(panoptic3d_tests PRIVATE
    P3D_TEST_DATA_DIR="${CMAKE_SOURCE_DIR}/tests/data"
    P3D_SAMPLES_DIR="${CMAKE_SOURCE_DIR}/data/samples"
    P3D_CLI_PATH="$<TARGET_FILE:panoptic3d>")
  add_dependencies(panoptic3d_tests panoptic3d)
  include(GoogleTest)
  gtest_discover_tests(panoptic3d_tests DISCOVERY_TIMEOUT 120)
  # The viewer in a real browser: Debian's chromium driven by playwright-core (scripts/setup.sh
  # installs both). No silent skip: the test fails when either is missing.
  add_test(NAME viewer.browser
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/viewer/run.sh $<TARGET_FILE:panoptic3d>
           WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  set_tests_properties(viewer.browser PROPERTIES TIMEOUT 300)
  add_test(NAME report.browser
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/report/run.sh $<TARGET_FILE:panoptic3d>)
  set_tests_properties(report.browser PROPERTIES TIMEOUT 300)
  # The installed package and a program built against it (examples/embed).
  add_test(NAME install.embed
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/install/run.sh ${CMAKE_BINARY_DIR} ${CMAKE_SOURCE_DIR})
  set_tests_properties(install.embed PROPERTIES TIMEOUT 900)
  # scripts/sweep_settings.sh (inference settings scored on a list) on the shipped view.
  add_test(NAME sweep.settings
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/sweep/run.sh $<TARGET_FILE:panoptic3d> ${CMAKE_SOURCE_DIR})
  # scripts/ablation_2d.sh as the 2D fine-tuning ablation (make finetune-2d) on the shipped views.
  add_test(NAME finetune.ablation
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/finetune/run.sh $<TARGET_FILE:panoptic3d> ${CMAKE_SOURCE_DIR})
  set_tests_properties(finetune.ablation PROPERTIES TIMEOUT 300)
  # The retraining chain (make retrain) end to end on the shipped view with configs cut short.
  add_test(NAME retrain.chain
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/retrain/run.sh $<TARGET_FILE:panoptic3d> ${CMAKE_SOURCE_DIR})
  set_tests_properties(retrain.chain PROPERTIES TIMEOUT 600)
  # The continuation chain (make continue) from the shipped models on the shipped view.
  add_test(NAME continue.chain
           COMMAND bash ${CMAKE_SOURCE_DIR}/tests/continue/run.sh $<TARGET_FILE:panoptic3d> ${CMAKE_SOURCE_DIR})
  set_tests_properties(continue.chain PROPERTIES TIMEOUT 600)
endif()

if(P3D_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  file(GLOB P3D_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/bench/*.cpp)
  foreach(src ${P3D_BENCH_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_link_libraries(${name} PRIVATE panoptic3d_lib benchmark::benchmark)
  endforeach()
endif()
