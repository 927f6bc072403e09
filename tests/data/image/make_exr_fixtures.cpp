// SPDX-License-Identifier: MIT
// Writes the OpenEXR fixtures of tests/test_exr.cpp with the OpenEXR API directly (not
// p3d::io::write_exr_depth). Build and run from this directory:
//   g++ -std=c++17 make_exr_fixtures.cpp $(pkg-config --cflags --libs OpenEXR) -o /tmp/mkexr && /tmp/mkexr
#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfOutputFile.h>
#include <half.h>

#include <cstdint>
#include <string>
#include <vector>

namespace {

struct Channel {
  std::string name;
  Imf::PixelType type;
  std::vector<char> data;  // w * h samples of the channel's type
};

void write(const char* path, const Imath::Box2i& display, const Imath::Box2i& data_window, Imf::Compression c,
           std::vector<Channel>& channels) {
  Imf::Header header(display, data_window);
  header.compression() = c;
  const int w = data_window.max.x - data_window.min.x + 1;
  Imf::FrameBuffer fb;
  for (Channel& ch : channels) {
    header.channels().insert(ch.name, Imf::Channel(ch.type));
    const size_t size = ch.type == Imf::HALF ? 2 : 4;
    fb.insert(ch.name, Imf::Slice::Make(ch.type, ch.data.data(), data_window, size, size * w));
  }
  Imf::OutputFile file(path, header);
  file.setFrameBuffer(fb);
  file.writePixels(data_window.max.y - data_window.min.y + 1);
}

template <class T>
Channel make(const std::string& name, Imf::PixelType type, int w, int h, T (*value)(int, int)) {
  Channel ch{name, type, std::vector<char>(sizeof(T) * w * h)};
  T* p = reinterpret_cast<T*>(ch.data.data());
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) p[y * w + x] = value(x, y);
  return ch;
}

}  // namespace

int main() {
  // 1. "Z" HALF, PIZ, data window (3,2)-(7,5) inside display window (0,0)-(9,7);
  //    Z(x, y) = 0.5 + 0.25 x + y in data-window coordinates, except Z(4, 3) = 65504 (half max).
  {
    std::vector<Channel> chs{make<half>("Z", Imf::HALF, 5, 4, [](int x, int y) {
      return half(x == 4 && y == 3 ? 65504.0f : 0.5f + 0.25f * x + 1.0f * y);
    })};
    write("z_half_piz_window.exr", Imath::Box2i({0, 0}, {9, 7}), Imath::Box2i({3, 2}, {7, 5}), Imf::PIZ_COMPRESSION,
          chs);
  }
  // 2. R, G, B FLOAT, ZIP, 4x3: R = 1.5 + x + 10 y + 0.001, G = -R, B = 0.
  {
    auto r = [](int x, int y) { return 1.5f + x + 10.0f * y + 0.001f; };
    std::vector<Channel> chs{
        make<float>("R", Imf::FLOAT, 4, 3, [](int x, int y) { return 1.5f + x + 10.0f * y + 0.001f; }),
        make<float>("G", Imf::FLOAT, 4, 3, [](int x, int y) { return -(1.5f + x + 10.0f * y + 0.001f); }),
        make<float>("B", Imf::FLOAT, 4, 3, [](int, int) { return 0.0f; })};
    (void)r;
    write("rgb_float_zip.exr", Imath::Box2i({0, 0}, {3, 2}), Imath::Box2i({0, 0}, {3, 2}), Imf::ZIP_COMPRESSION, chs);
  }
  // 3. Blender-style multilayer channel names, FLOAT, no compression, 3x2, data window origin
  //    (-2,-1): "View Layer.Combined.{R,G,B,A}" = 0.25 and "View Layer.Depth.Z" = 2 + x + 0.5 y.
  {
    auto c = [](int, int) { return 0.25f; };
    std::vector<Channel> chs{
        make<float>("View Layer.Combined.A", Imf::FLOAT, 3, 2, c),
        make<float>("View Layer.Combined.B", Imf::FLOAT, 3, 2, c),
        make<float>("View Layer.Combined.G", Imf::FLOAT, 3, 2, c),
        make<float>("View Layer.Combined.R", Imf::FLOAT, 3, 2, c),
        make<float>("View Layer.Depth.Z", Imf::FLOAT, 3, 2, [](int x, int y) { return 2.0f + x + 0.5f * y; })};
    write("blender_layers_none.exr", Imath::Box2i({-2, -1}, {0, 0}), Imath::Box2i({-2, -1}, {0, 0}),
          Imf::NO_COMPRESSION, chs);
  }
  // 4. A single UINT channel "object_index", PXR24 (lossless for UINT), 2x2.
  {
    std::vector<Channel> chs{make<uint32_t>("object_index", Imf::UINT, 2, 2, [](int x, int y) {
      static const uint32_t v[4] = {0u, 1u, 123456u, 16777216u};
      return v[y * 2 + x];
    })};
    write("uint_pxr24.exr", Imath::Box2i({0, 0}, {1, 1}), Imath::Box2i({0, 0}, {1, 1}), Imf::PXR24_COMPRESSION, chs);
  }
  // 5. No depth-like channel: "G" and "B" HALF, ZIP, 2x2.
  {
    std::vector<Channel> chs{make<half>("B", Imf::HALF, 2, 2, [](int, int) { return half(1.0f); }),
                             make<half>("G", Imf::HALF, 2, 2, [](int, int) { return half(2.0f); })};
    write("no_depth.exr", Imath::Box2i({0, 0}, {1, 1}), Imath::Box2i({0, 0}, {1, 1}), Imf::ZIP_COMPRESSION, chs);
  }
  return 0;
}
