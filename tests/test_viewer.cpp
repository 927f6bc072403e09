// SPDX-License-Identifier: MIT
// The HTML writer of `panoptic3d view` (the page itself is tested in chromium: tests/viewer/).
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <thread>

#include "io/ply.h"
#include "test_util.h"
#include "viewer/viewer.h"

using namespace p3d;
namespace fs = std::filesystem;

TEST(Base64, Rfc4648Vectors) {
  const std::pair<const char*, const char*> cases[] = {{"", ""},         {"f", "Zg=="},         {"fo", "Zm8="},
                                                       {"foo", "Zm9v"},  {"foob", "Zm9vYg=="},  {"fooba", "Zm9vYmE="},
                                                       {"foobar", "Zm9vYmFy"}};
  for (const auto& [in, out] : cases) EXPECT_EQ(viewer::base64_encode(in, std::strlen(in)), out) << in;
  const uint8_t bytes[] = {0xff, 0xfe, 0x00};
  EXPECT_EQ(viewer::base64_encode(bytes, 3), "//4A");
}

class ViewerHtml : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = ::testing::TempDir() + "/p3d_viewer_" + std::to_string(::getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

TEST_F(ViewerHtml, EmbedsLayersAsBase64AndThreeJs) {
  ASSERT_TRUE(viewer::viewer_available());
  io::Mesh m;
  m.positions = {{0, 0, 1}, {1, 0, 1}, {0, 1, 1}};
  m.semantic = {3, 3, 10};
  m.instance = {7, 7, 0};
  m.faces = {{0, 1, 2}};
  io::write_ply(dir_ + "/mesh.ply", m);
  { std::ofstream(dir_ + "/broken.ply") << "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n"; }
  const std::string html = viewer::build_viewer_html(dir_);
  // Positions as little-endian float32 bytes in base64, not as number lists.
  const float pos[9] = {0, 0, 1, 1, 0, 1, 0, 1, 1};
  EXPECT_NE(html.find(viewer::base64_encode(pos, sizeof(pos))), std::string::npos);
  const int32_t sem[3] = {3, 3, 10};
  EXPECT_NE(html.find(viewer::base64_encode(sem, sizeof(sem))), std::string::npos);
  EXPECT_NE(html.find("broken.ply"), std::string::npos);  // the error names the file
  EXPECT_NE(html.find("Copyright 2010-2023 Three.js Authors"), std::string::npos);
  EXPECT_EQ(html.find("{{"), std::string::npos);  // every placeholder filled
}

TEST_F(ViewerHtml, BadFoldersAreInputErrors) {
  EXPECT_NE(test::input_error_of([&] { viewer::build_viewer_html(dir_); }).find("no .ply files"), std::string::npos);
  EXPECT_NE(test::input_error_of([&] { viewer::build_viewer_html(dir_ + "/absent"); }).find("not a directory"),
            std::string::npos);
  io::Mesh m;
  m.positions = {{0, 0, 1}};
  io::write_ply(dir_ + "/p.ply", m);
  { std::ofstream(dir_ + "/camera.json") << "{\"fx\": 1}"; }
  EXPECT_NE(test::input_error_of([&] { viewer::build_viewer_html(dir_); }).find("camera.json: missing number 'fy'"),
            std::string::npos);
}

TEST(ViewerServe, AnswersOneRequestOnLoopback) {
  const int port = 20000 + ::getpid() % 20000;
  std::thread server([&] { viewer::serve_html("<html>hello</html>", port, 1); });
  std::string reply;
  for (int attempt = 0; attempt < 100 && reply.empty(); ++attempt) {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(port));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0) {
      const char req[] = "GET / HTTP/1.0\r\n\r\n";
      (void)::send(fd, req, sizeof(req) - 1, 0);
      char buf[512];
      ssize_t n;
      while ((n = ::recv(fd, buf, sizeof(buf), 0)) > 0) reply.append(buf, static_cast<size_t>(n));
    } else {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ::close(fd);
  }
  server.join();
  EXPECT_EQ(reply.rfind("HTTP/1.0 200 OK", 0), 0u) << reply;
  EXPECT_NE(reply.find("<html>hello</html>"), std::string::npos);
  EXPECT_NE(test::input_error_of([] { viewer::serve_html("x", 70000, 1); }).find("port"), std::string::npos);
}
