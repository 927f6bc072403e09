# SPDX-License-Identifier: MIT
# A program of its own that embeds Panoptic3D through its installed CMake package:
#   cmake --install build --prefix /opt/panoptic3d            (in the Panoptic3D tree)
#   cmake -S examples/embed -B /tmp/embed -DCMAKE_PREFIX_PATH=/opt/panoptic3d && cmake --build /tmp/embed
#   /tmp/embed/reconstruct_photo photo.jpg out_prefix
cmake_minimum_required(VERSION 3.18)
project(panoptic3d_embed_example LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Panoptic3D 0.1 REQUIRED)
add_executable(reconstruct_photo reconstruct_photo.cpp)
target_link_libraries(reconstruct_photo PRIVATE Panoptic3D::panoptic3d)
# The installed shipped model, the program's default.
target_compile_definitions(reconstruct_photo PRIVATE P3D_EXAMPLE_MODEL="${Panoptic3D_DATA_DIR}/models/panoptic_cpu.pt")
