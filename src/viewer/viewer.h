// SPDX-License-Identifier: MIT
#pragma once

#include <string>
#include <vector>

namespace p3d::viewer {

/// True when the build embedded three.js (viewer/node_modules present at configure time).
bool viewer_available();

/// One self-contained HTML page (works from file://, no network) showing every `*.ply` of `dir`
/// (meshes and point clouds, with semantic/instance vertex properties when present), the camera
/// frustum (`camera.json`: fx, fy, cx, cy, width, height) and the input image (`input.png` or
/// `input.jpg`) when present. Layers named gt_* and pred* are shown side by side. A PLY that cannot
/// be read is listed as an error in the page instead of failing the whole page. Buffers are
/// embedded as base64 of their little-endian bytes.
/// `title` names the page; empty: the folder's name.
std::string build_viewer_html(const std::string& dir, const std::string& title = "");

/// Serves `html` at http://127.0.0.1:<port>/ until `max_requests` requests were answered
/// (0 = forever). Binds to the loopback interface only.
void serve_html(const std::string& html, int port, int max_requests = 0);

/// RFC 4648 base64 of `size` bytes.
std::string base64_encode(const void* data, size_t size);

}  // namespace p3d::viewer
