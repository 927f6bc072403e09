// SPDX-License-Identifier: MIT
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "io/mesh.h"

namespace p3d::io {

/// Body encodings the PLY writer can produce (the reader also accepts binary_big_endian).
enum class PlyFormat { kAscii, kBinaryLittleEndian };

/// Encodes `mesh` as a PLY file in memory. The header is
///   ply
///   format ascii 1.0 | format binary_little_endian 1.0
///   comment written by panoptic3d
///   element vertex #V
///   property float x / y / z
///   property float nx / ny / nz            (only when mesh.normals is non-empty)
///   property uchar red / green / blue      (only when mesh.colors is non-empty)
///   property int semantic                  (only when mesh.semantic is non-empty)
///   property int instance                  (only when mesh.instance is non-empty)
///   element face #F                        (only when mesh.faces is non-empty)
///   property list uchar int vertex_indices
///   end_header
/// Point clouds carry no face element at all: MeshLab, Open3D (read_point_cloud and
/// read_triangle_mesh) and Blender's importer all accept a vertex-only file, whereas some
/// point-cloud tools treat any face element as "this is a mesh".
/// ASCII bodies print floats in the shortest form that reads back to the same bits, so both
/// formats round-trip bit-exactly through decode_ply. Throws InputError (from Mesh::validate,
/// named "<memory>") on an inconsistent mesh.
std::vector<uint8_t> encode_ply(const Mesh& mesh,
                                PlyFormat format = PlyFormat::kBinaryLittleEndian);

/// encode_ply, written atomically to `path` (errors name `path`).
void write_ply(const std::string& path, const Mesh& mesh,
               PlyFormat format = PlyFormat::kBinaryLittleEndian);

/// Decodes a PLY file held in memory; `name` (a path or "<memory>") starts every error message.
///
/// Accepts ascii, binary_little_endian and binary_big_endian bodies; every scalar type under either
/// name (char/int8, uchar/uint8, short/int16, ushort/uint16, int/int32, uint/uint32,
/// float/float32, double/float64); `comment` and `obj_info` lines; CRLF header lines.
/// Element "vertex" (required) is mapped by property name, in any order:
///   x y z (required)                       -> positions (converted to float32)
///   nx ny nz | normal_x normal_y normal_z  -> normals
///   red green blue | r g b | diffuse_red diffuse_green diffuse_blue -> colors; integer types
///     are taken as 0..255 (16-bit ones scaled down by 257), float types as 0..1 (rounded ×255),
///     values outside the range clamped
///   semantic | semantic_label | label      -> semantic (first name present wins)
///   instance | instance_id | object_id     -> instance
/// Other vertex properties (alpha, quality, lists...) are skipped. Element "face" takes its
/// indices from the list property `vertex_indices` or `vertex_index` (any integer count and index
/// types); polygons with more than 3 corners are fan-triangulated (0,i,i+1), rows with fewer than 3
/// corners are checked but make no triangle. Every other element
/// (edge, material, ...) and property is skipped, in ascii and binary alike.
///
/// Throws InputError naming `name` and the element/property/row at fault for: a malformed
/// header, element counts larger than the remaining bytes could hold, a truncated body, bytes or
/// tokens left after the last element (wrong counts), non-numeric ascii tokens, integer values out
/// of their type's range, face indices outside [0, #V), and
/// non-finite positions or colours.
Mesh decode_ply(const uint8_t* data, size_t size, const std::string& name);

/// Reads and decodes the PLY file at `path` (errors name `path`).
Mesh read_ply(const std::string& path);

}  // namespace p3d::io
