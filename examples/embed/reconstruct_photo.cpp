// SPDX-License-Identifier: MIT
// A photo in, a labelled mesh and its objects out: the library's photo API in a program of its own.
//   reconstruct_photo PHOTO OUT_PREFIX [MODEL]
// writes OUT_PREFIX_panoptic.ply / _semantic.ply / _instance.ply and prints one line per object.
#include <cstdio>
#include <exception>
#include <optional>
#include <string>

#include "core/error.h"
#include "geometry/camera.h"
#include "geometry/panoptic_mesh.h"
#include "io/image.h"
#include "reconstruct/photo.h"

int main(int argc, char** argv) {
  if (argc < 3 || argc > 4) {
    std::fprintf(stderr, "usage: %s PHOTO OUT_PREFIX [MODEL]\n", argv[0]);
    return 1;
  }
  try {
    // The photo first: a bad one is refused before the model is loaded. Its camera from its Exif
    // 35 mm equivalent focal length, as `panoptic3d reconstruct` does; without one, the model's
    // (pass a p3d::geometry::Intrinsics at the photo's size when the photo's are known).
    p3d::io::PhotoExif exif;
    const p3d::io::Image8 photo = p3d::io::read_photo_rgb8(argv[1], &exif);
    const std::string model = argc == 4 ? argv[3] : P3D_EXAMPLE_MODEL;
    auto engine = p3d::reconstruct::PhotoReconstructor::from_file(model);
    std::optional<p3d::geometry::Intrinsics> camera;
    if (exif.focal_length_35mm)
      camera = p3d::geometry::Intrinsics::from_35mm_equivalent(*exif.focal_length_35mm, photo.width, photo.height);
    const auto result = engine.run(photo, camera, argv[1]);
    p3d::geometry::write_panoptic_meshes(argv[2], result.reconstruction.mesh);
    std::printf("%zu objects, %zu triangles\n", result.objects.size(), result.reconstruction.mesh.faces.size());
    for (const auto& o : result.objects)
      std::printf("object %d %s: %lld voxels, box (%.2f %.2f %.2f) - (%.2f %.2f %.2f) m\n", o.id, o.name.c_str(),
                  static_cast<long long>(o.voxels), o.box_min[0], o.box_min[1], o.box_min[2], o.box_max[0],
                  o.box_max[1], o.box_max[2]);
    return 0;
  } catch (const p3d::InputError& e) {  // a photo or model file that cannot be used
    std::fprintf(stderr, "reconstruct_photo: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "reconstruct_photo: error: %s\n", e.what());
    return 3;
  }
}
