// SPDX-License-Identifier: MIT
#include "viewer/viewer.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/html.h"
#include "core/labels.h"
#include "io/ply.h"

namespace p3d::viewer {

// Defined in the build-generated viewer_assets.cpp (see CMakeLists.txt).
extern const char* const kThreeModuleSource;
extern const char* const kViewerTemplate;
extern const char* const kViewerApp;
extern const bool kViewerAssetsEmbedded;

namespace fs = std::filesystem;

bool viewer_available() { return kViewerAssetsEmbedded; }

std::string base64_encode(const void* data, size_t size) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  const auto* p = static_cast<const uint8_t*>(data);
  std::string out;
  out.reserve((size + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < size; i += 3) {
    const uint32_t v = (uint32_t{p[i]} << 16) | (uint32_t{p[i + 1]} << 8) | p[i + 2];
    out += kAlphabet[v >> 18];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += kAlphabet[v & 63];
  }
  if (i < size) {
    const uint32_t v = (uint32_t{p[i]} << 16) | (i + 1 < size ? uint32_t{p[i + 1]} << 8 : 0);
    out += kAlphabet[v >> 18];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < size ? kAlphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

namespace {

template <class T>
std::string b64(const std::vector<T>& v) {
  return v.empty() ? std::string() : base64_encode(v.data(), v.size() * sizeof(T));
}

nlohmann::json layer_json(const std::string& name, const io::Mesh& mesh) {
  nlohmann::json j;
  j["name"] = name;
  j["count"] = mesh.positions.size();
  j["positions"] = b64(mesh.positions);
  j["colors"] = mesh.colors.empty() ? nlohmann::json(nullptr) : nlohmann::json(b64(mesh.colors));
  j["semantic"] = mesh.semantic.empty() ? nlohmann::json(nullptr) : nlohmann::json(b64(mesh.semantic));
  j["instance"] = mesh.instance.empty() ? nlohmann::json(nullptr) : nlohmann::json(b64(mesh.instance));
  j["faces"] = mesh.faces.empty() ? nlohmann::json(nullptr) : nlohmann::json(b64(mesh.faces));
  j["error"] = nullptr;
  return j;
}

}  // namespace

std::string build_viewer_html(const std::string& dir, const std::string& title) {
  P3D_CHECK_INPUT(viewer_available(), "view: this build has no embedded three.js (run scripts/setup.sh, which runs npm ci in viewer/, then rebuild)");
  P3D_CHECK_INPUT(fs::is_directory(dir), dir, ": not a directory");
  std::vector<std::string> plys;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_regular_file() && e.path().extension() == ".ply") plys.push_back(e.path().filename().string());
  std::sort(plys.begin(), plys.end());
  P3D_CHECK_INPUT(!plys.empty(), dir, ": no .ply files to show");

  nlohmann::json data;
  const std::string folder = fs::path(dir).filename().string();
  data["title"] = !title.empty() ? title : folder.empty() ? dir : folder;
  data["layers"] = nlohmann::json::array();
  for (const std::string& f : plys) {
    const std::string name = fs::path(f).stem().string();
    try {
      data["layers"].push_back(layer_json(name, io::read_ply(dir + "/" + f)));
    } catch (const InputError& e) {
      data["layers"].push_back({{"name", name}, {"error", e.what()}});
    }
  }
  nlohmann::json palette = nlohmann::json::array(), names = nlohmann::json::array();
  for (int c = 0; c < kNumClasses; ++c) {
    const auto rgb = class_color(c);
    palette.push_back({rgb[0], rgb[1], rgb[2]});
    names.push_back(class_name(c));
  }
  data["palette"] = palette;
  data["class_names"] = names;
  data["camera"] = nullptr;
  if (fs::exists(dir + "/camera.json")) {
    std::ifstream in(dir + "/camera.json");
    try {
      const nlohmann::json cam = nlohmann::json::parse(in);
      for (const char* key : {"fx", "fy", "cx", "cy", "width", "height"})
        P3D_CHECK_INPUT(cam.contains(key) && cam[key].is_number(), dir, "/camera.json: missing number '", key, "'");
      data["camera"] = cam;
    } catch (const nlohmann::json::exception& e) {
      throw InputError(str_cat(dir, "/camera.json: ", e.what()));
    }
  }
  data["image"] = nullptr;
  for (const char* image : {"input.png", "input.jpg"}) {
    const std::string path = dir + "/" + image;
    if (!fs::exists(path)) continue;
    const std::vector<uint8_t> bytes = read_file_bytes(path);
    data["image"] = str_cat("data:image/", image[6] == 'p' ? "png" : "jpeg", ";base64,", base64_encode(bytes.data(), bytes.size()));
    break;
  }

  std::string html = kViewerTemplate;
  replace_once(html, "{{TITLE}}", html_escape(data["title"].get<std::string>()));
  replace_once(html, "{{DATA}}", script_safe(data.dump()));
  replace_once(html, "{{THREE}}", script_safe(kThreeModuleSource));
  replace_once(html, "{{APP}}", script_safe(kViewerApp));
  return html;
}

void serve_html(const std::string& html, int port, int max_requests) {
  P3D_CHECK_INPUT(port > 0 && port < 65536, "view: --serve port must be in 1..65535, got ", port);
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  P3D_CHECK_INPUT(fd >= 0, "view: cannot create a socket: ", std::strerror(errno));
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 || ::listen(fd, 8) != 0) {
    const std::string reason = std::strerror(errno);
    ::close(fd);
    throw InputError(str_cat("view: cannot listen on 127.0.0.1:", port, ": ", reason));
  }
  const std::string header = str_cat("HTTP/1.0 200 OK\r\nContent-Type: text/html; charset=utf-8\r\nContent-Length: ",
                                     html.size(), "\r\nConnection: close\r\n\r\n");
  for (int served = 0; max_requests == 0 || served < max_requests; ++served) {
    const int client = ::accept(fd, nullptr, nullptr);
    if (client < 0) continue;
    char buf[4096];
    (void)::recv(client, buf, sizeof(buf), 0);  // one page: any request gets it
    for (const std::string* part : {&header, &html}) {
      size_t sent = 0;
      while (sent < part->size()) {
        const ssize_t n = ::send(client, part->data() + sent, part->size() - sent, MSG_NOSIGNAL);
        if (n <= 0) break;
        sent += static_cast<size_t>(n);
      }
    }
    ::close(client);
  }
  ::close(fd);
}

}  // namespace p3d::viewer
