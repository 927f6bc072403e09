// SPDX-License-Identifier: MIT
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <string>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/obj.h"

namespace p3d::io {
namespace {

using ::testing::HasSubstr;
using I3 = std::array<int32_t, 3>;
using F3 = std::array<float, 3>;

const std::string kData = std::string(P3D_TEST_DATA_DIR) + "/mesh/";

ObjModel parse(const std::string& text) { return parse_obj(text, "t.obj", nullptr); }

std::string obj_error(const std::string& text,
                      const std::function<std::string(const std::string&)>& load = nullptr) {
  try {
    parse_obj(text, "bad.obj", load);
  } catch (const InputError& e) {
    return e.what();
  }
  return "<no error>";
}

const std::string kSquare =
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
    "vt 0 0\nvt 1 0\nvt 1 1\n"
    "vn 0 0 1\nvn 0 0 -1\n";

TEST(Obj, EveryFaceSyntax) {
  const ObjModel m = parse(kSquare +
                           "f 1 2 3\n"
                           "f 1/1 2/2 3/3\n"
                           "f 1//1 2//2 3//1\n"
                           "f 1/3/2 2/2/1 4/1/2\n"
                           "f -4 -3 -1\n"
                           "f -4/-3/-2 -3/-2/-1 -2/-1/-1\n");
  ASSERT_EQ(m.positions.size(), 4u);
  ASSERT_EQ(m.texcoords.size(), 3u);
  ASSERT_EQ(m.normals.size(), 2u);
  ASSERT_EQ(m.faces.size(), 6u);
  const I3 none{-1, -1, -1};
  EXPECT_EQ(m.faces[0].v, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[0].vt, none);
  EXPECT_EQ(m.faces[0].vn, none);
  EXPECT_EQ(m.faces[1].v, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[1].vt, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[1].vn, none);
  EXPECT_EQ(m.faces[2].vt, none);
  EXPECT_EQ(m.faces[2].vn, (I3{0, 1, 0}));
  EXPECT_EQ(m.faces[3].v, (I3{0, 1, 3}));
  EXPECT_EQ(m.faces[3].vt, (I3{2, 1, 0}));
  EXPECT_EQ(m.faces[3].vn, (I3{1, 0, 1}));
  EXPECT_EQ(m.faces[4].v, (I3{0, 1, 3}));
  EXPECT_EQ(m.faces[5].v, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[5].vt, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[5].vn, (I3{0, 1, 1}));
  for (const auto& f : m.faces) EXPECT_EQ(f.material, -1);
}

TEST(Obj, RelativeIndicesFollowTheVerticesReadSoFar) {
  const ObjModel m = parse("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf -3 -2 -1\n");
  ASSERT_EQ(m.faces.size(), 2u);
  EXPECT_EQ(m.faces[0].v, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[1].v, (I3{1, 2, 3}));
}

TEST(Obj, PolygonsAreFanned) {
  const ObjModel m = parse("v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nf 1 2 3 4 5\nf 1 2\n");
  ASSERT_EQ(m.faces.size(), 3u);  // pentagon -> 3 triangles; the 2-corner edge -> none
  EXPECT_EQ(m.faces[0].v, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[1].v, (I3{0, 2, 3}));
  EXPECT_EQ(m.faces[2].v, (I3{0, 3, 4}));
}

TEST(Obj, VertexExtrasLinesAndWhitespace) {
  const std::string text =
      "# a comment line\r\n"
      "o object\r\ng group a\r\ns 1\r\nmg off\r\n"
      "v\t1 2 3 1.0\r\n"                          // w
      "v 4 5 6 0.5 0.25 0.125\r\n"                // vertex colour
      "v 7 8 9   # trailing comment\r\n"
      "vt 0.5\r\nvt 0.25 0.75 0\r\n"
      "l 1 2\r\np 3\r\n"
      "f\t1 2 3\r\n";
  const ObjModel m = parse(text);
  ASSERT_EQ(m.positions.size(), 3u);
  EXPECT_EQ(m.positions[0], (F3{1, 2, 3}));
  EXPECT_EQ(m.positions[1], (F3{4, 5, 6}));
  EXPECT_EQ(m.positions[2], (F3{7, 8, 9}));
  ASSERT_EQ(m.texcoords.size(), 2u);
  EXPECT_EQ(m.texcoords[0], (std::array<float, 2>{0.5f, 0.0f}));
  EXPECT_EQ(m.texcoords[1], (std::array<float, 2>{0.25f, 0.75f}));
  ASSERT_EQ(m.faces.size(), 1u);
  EXPECT_EQ(m.faces[0].v, (I3{0, 1, 2}));
}

TEST(Obj, MaterialsFromMtllibAndUsemtl) {
  std::map<std::string, std::string> files = {
      {"a.mtl", "newmtl red\nKd 1 0 0\nnewmtl green\nKd 0 1 0\n"},
      {"b.mtl", "newmtl blue\nKd 0 0 1\nnewmtl red\nKd 0.5 0.5 0.5\n"},
      {"late.mtl", "newmtl late one\nKd 0.1 0.2 0.3\n"}};
  std::vector<std::string> loaded;
  auto load = [&](const std::string& f) {
    loaded.push_back(f);
    auto it = files.find(f);
    if (it == files.end()) throw InputError(f + ": file not found");
    return it->second;
  };
  const ObjModel m = parse_obj(kSquare +
                                   "mtllib a.mtl\nmtllib b.mtl\n"
                                   "f 1 2 3\n"
                                   "usemtl green\nf 1 2 3\n"
                                   "usemtl red\nf 1 2 4\n"
                                   "usemtl missing material\nf 2 3 4\n"
                                   "usemtl late one\nf 1 3 4\n"
                                   "mtllib late.mtl\n"
                                   "usemtl blue\nf 4 3 2\n",
                               "t.obj", load);
  EXPECT_EQ(loaded, (std::vector<std::string>{"a.mtl", "b.mtl", "late.mtl"}));
  ASSERT_EQ(m.materials.size(), 5u);
  EXPECT_EQ(m.materials[0].name, "red");
  EXPECT_EQ(m.materials[0].diffuse, (F3{1, 0, 0}));  // first definition wins
  EXPECT_EQ(m.materials[1].name, "green");
  EXPECT_EQ(m.materials[2].name, "blue");
  // usemtl of an undefined name: a material with the defaults.
  EXPECT_EQ(m.materials[3].name, "missing material");
  EXPECT_EQ(m.materials[3].diffuse, (F3{0.8f, 0.8f, 0.8f}));
  EXPECT_EQ(m.materials[3].opacity, 1.0f);
  EXPECT_TRUE(m.materials[3].diffuse_texture.empty());
  // ...replaced when a later mtllib defines it.
  EXPECT_EQ(m.materials[4].name, "late one");
  EXPECT_EQ(m.materials[4].diffuse, (F3{0.1f, 0.2f, 0.3f}));
  ASSERT_EQ(m.faces.size(), 6u);
  EXPECT_EQ(m.faces[0].material, -1);
  EXPECT_EQ(m.faces[1].material, 1);
  EXPECT_EQ(m.faces[2].material, 0);
  EXPECT_EQ(m.faces[3].material, 3);
  EXPECT_EQ(m.faces[4].material, 4);
  EXPECT_EQ(m.faces[5].material, 2);
  // Without a loader mtllib is ignored and usemtl still creates materials.
  const ObjModel no_loader = parse(kSquare + "mtllib a.mtl\nusemtl red\nf 1 2 3\n");
  ASSERT_EQ(no_loader.materials.size(), 1u);
  EXPECT_EQ(no_loader.materials[0].diffuse, (F3{0.8f, 0.8f, 0.8f}));
  // Loader errors name the OBJ line and the MTL file.
  EXPECT_THAT(obj_error("v 0 0 0\nmtllib nope.mtl\n", load),
              HasSubstr("bad.obj:2: mtllib 'nope.mtl': nope.mtl: file not found"));
}

TEST(Obj, MtlValues) {
  const std::vector<Material> mats = parse_mtl(
      "# exported\r\n"
      "Ns 20\n"  // before any newmtl: ignored
      "newmtl wood\n"
      "\tKa 0.1 0.2 0.3\n"
      "Kd 0.5 0.5 0.5\n"
      "Ks 0.9 0.8 0.7\n"
      "Ns 96.078431\n"
      "Ni 1.5\nillum 2\nKe 0 0 0\n"
      "d 0.75\n"
      "map_Kd -s 2 2 1 -o 0.5 0.5 0 textures/oak.jpg\n"
      "map_Bump bump.png\n"
      "newmtl glass\n"
      "d 0.5\n"
      "Tr 0.25\n"
      "newmtl tinted\n"
      "Tr 0.9\n"
      "map_Kd plain texture.png\n"
      "newmtl name with spaces # and a hash\n",
      "m.mtl");
  ASSERT_EQ(mats.size(), 4u);
  const Material& w = mats[0];
  EXPECT_EQ(w.name, "wood");
  EXPECT_EQ(w.ambient, (F3{0.1f, 0.2f, 0.3f}));
  EXPECT_EQ(w.diffuse, (F3{0.5f, 0.5f, 0.5f}));
  EXPECT_EQ(w.specular, (F3{0.9f, 0.8f, 0.7f}));
  EXPECT_FLOAT_EQ(w.shininess, 96.078431f);
  EXPECT_EQ(w.opacity, 0.75f);
  EXPECT_EQ(w.diffuse_texture, "textures/oak.jpg");
  EXPECT_EQ(mats[1].name, "glass");
  EXPECT_EQ(mats[1].opacity, 0.5f);           // d wins over Tr (tinyobjloader, in any order)
  EXPECT_EQ(mats[1].diffuse, (F3{0, 0, 0}));  // no Kd: tinyobjloader's 0
  EXPECT_FLOAT_EQ(mats[2].opacity, 0.1f);     // 1 - Tr
  EXPECT_EQ(mats[2].diffuse_texture, "plain texture.png");  // no options: the rest of the line
  // A name is the rest of its line: a '#' in it is part of it (Sweet Home 3D's Reallusion
  // models use materials such as "Material#25").
  EXPECT_EQ(mats[3].name, "name with spaces # and a hash");
}

TEST(Obj, ParseErrors) {
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n"),
              HasSubstr("bad.obj:4: vertex index 0 or not a number (OBJ indices start at 1)"));
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 two 3\n"),
              HasSubstr("bad.obj:4: vertex index 0 or not a number"));
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
              HasSubstr("bad.obj:4: vertex index 4 out of range (the file defines 3)"));
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nf -3 1 2\n"),
              HasSubstr("bad.obj:3: vertex index -3 out of range (2 defined so far)"));
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/1 3/1\n"),
              HasSubstr("bad.obj:4: texcoord index 1 out of range (the file defines 0)"));
  // A face's line is found among the faces of 3+ corners (those tinyobjloader hands over).
  EXPECT_THAT(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\nf 1 2 3\nf 1//2 2//1 3//1\nvn 0 0 1\n"),
              HasSubstr("bad.obj:6: normal index 2 out of range (the file defines 1)"));
  EXPECT_THAT(obj_error("v 0 0 0\nv 0 0 1e39\n"), HasSubstr("bad.obj:2: non-finite vertex position"));
  EXPECT_THAT(obj_error("v 0 0 0\nvn 0 1e39 0\n"), HasSubstr("bad.obj:2: non-finite normal"));
  EXPECT_THAT(obj_error("vt 0 1e39\n"), HasSubstr("bad.obj:1: non-finite texture coordinate"));
}

TEST(Obj, RealModelFixture) {
  // Sweet Home 3D furniture "Tatami" (Blend Swap CC-0 library), see tests/data/mesh/README.md.
  const ObjModel m = read_obj(kData + "tatami.obj");
  EXPECT_EQ(m.positions.size(), 16u);
  EXPECT_EQ(m.texcoords.size(), 45u);
  EXPECT_TRUE(m.normals.empty());
  EXPECT_EQ(m.faces.size(), 36u);  // 18 quads
  ASSERT_EQ(m.materials.size(), 2u);
  EXPECT_EQ(m.materials[0].name, "border");
  EXPECT_EQ(m.materials[0].diffuse_texture, "border.jpg");
  EXPECT_EQ(m.materials[1].name, "tatami");
  EXPECT_EQ(m.materials[1].diffuse, (F3{0.838799f, 0.644480f, 0.428691f}));
  EXPECT_EQ(m.materials[1].ambient, (F3{1, 1, 1}));
  EXPECT_EQ(m.materials[1].shininess, 1.0f);
  EXPECT_EQ(m.materials[1].diffuse_texture, "tatami.jpg");
  EXPECT_EQ(m.positions[1], (F3{46.51f, 0, 150}));
  // "f 1/1 2/2 4/3 3/4" under "usemtl tatami"
  EXPECT_EQ(m.faces[0].v, (I3{0, 1, 3}));
  EXPECT_EQ(m.faces[0].vt, (I3{0, 1, 2}));
  EXPECT_EQ(m.faces[1].v, (I3{0, 3, 2}));
  EXPECT_EQ(m.faces[1].vt, (I3{0, 2, 3}));
  for (int f = 0; f < 12; ++f) EXPECT_EQ(m.faces[f].material, 1);
  for (int f = 12; f < 36; ++f) EXPECT_EQ(m.faces[f].material, 0);
  // last line "f 16/27 7/45 5/25 15/28"
  EXPECT_EQ(m.faces[35].v, (I3{15, 4, 14}));
  EXPECT_EQ(m.faces[35].vt, (I3{26, 24, 27}));

  const Mesh mesh = to_mesh(m);
  EXPECT_EQ(mesh.faces.size(), 36u);
  EXPECT_TRUE(mesh.normals.empty());
  ASSERT_EQ(mesh.colors.size(), mesh.positions.size());
  // First vertex is used by a "tatami" face: Kd * 255 rounded.
  EXPECT_EQ(mesh.colors[0], (std::array<uint8_t, 3>{214, 164, 109}));
}

TEST(Obj, MissingMtlFileIsNamed) {
  const std::string dir = ::testing::TempDir() + "/p3d_obj_missing_mtl";
  make_directories(dir);
  write_file_atomic(dir + "/m.obj", std::string("mtllib gone.mtl\nv 0 0 0\n"));
  try {
    read_obj(dir + "/m.obj");
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("m.obj:1: mtllib 'gone.mtl': "));
    EXPECT_THAT(e.what(), HasSubstr("p3d_obj_missing_mtl/gone.mtl: file not found"));
  }
}

ObjModel sample_model() {
  ObjModel m;
  m.positions = {{0, 0, 0}, {1.5f, -0.0f, 1e-7f}, {3.4028235e38f, 2, 0.1f}, {-1, -2, -3}};
  m.texcoords = {{0, 0}, {1, 0.333333343f}};
  m.normals = {{0, 0, 1}, {0.577350259f, 0.577350259f, 0.577350259f}};
  ObjModel::Face a{{0, 1, 2}, {-1, -1, -1}, {-1, -1, -1}, -1};
  ObjModel::Face b{{0, 2, 3}, {0, 1, 1}, {-1, -1, -1}, 0};
  ObjModel::Face c{{1, 2, 3}, {-1, -1, -1}, {0, 1, 0}, 0};
  ObjModel::Face d{{3, 2, 1}, {1, 0, 1}, {1, 1, 0}, 1};
  m.faces = {a, b, c, d};
  Material wood;
  wood.name = "wood grain";
  wood.ambient = {0.1f, 0.2f, 0.3f};
  wood.diffuse = {0.4f, 0.5f, 0.6f};
  wood.specular = {0.7f, 0.8f, 0.9f};
  wood.shininess = 12.5f;
  wood.opacity = 0.25f;
  wood.diffuse_texture = "tex/wood grain.png";
  Material plain;
  plain.name = "plain";
  m.materials = {wood, plain};
  return m;
}

TEST(Obj, WriteThenReadRoundTrip) {
  const std::string dir = ::testing::TempDir() + "/p3d_obj_roundtrip";
  make_directories(dir);
  const ObjModel m = sample_model();
  write_obj(dir + "/model.obj", m, "model.mtl");
  ASSERT_TRUE(std::filesystem::exists(dir + "/model.mtl"));
  const ObjModel back = read_obj(dir + "/model.obj");
  auto same3 = [](const std::vector<F3>& x, const std::vector<F3>& y) {
    return x.size() == y.size() &&
           (x.empty() || std::memcmp(x.data(), y.data(), x.size() * sizeof(F3)) == 0);
  };
  EXPECT_TRUE(same3(m.positions, back.positions));
  EXPECT_TRUE(same3(m.normals, back.normals));
  EXPECT_EQ(m.texcoords, back.texcoords);
  ASSERT_EQ(back.faces.size(), m.faces.size());
  for (size_t f = 0; f < m.faces.size(); ++f) {
    EXPECT_EQ(back.faces[f].v, m.faces[f].v) << f;
    EXPECT_EQ(back.faces[f].vt, m.faces[f].vt) << f;
    EXPECT_EQ(back.faces[f].vn, m.faces[f].vn) << f;
    EXPECT_EQ(back.faces[f].material, m.faces[f].material) << f;
  }
  ASSERT_EQ(back.materials.size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(back.materials[i].name, m.materials[i].name);
    EXPECT_EQ(back.materials[i].ambient, m.materials[i].ambient);
    EXPECT_EQ(back.materials[i].diffuse, m.materials[i].diffuse);
    EXPECT_EQ(back.materials[i].specular, m.materials[i].specular);
    EXPECT_EQ(back.materials[i].shininess, m.materials[i].shininess);
    EXPECT_EQ(back.materials[i].opacity, m.materials[i].opacity);
    EXPECT_EQ(back.materials[i].diffuse_texture, m.materials[i].diffuse_texture);
  }
}

TEST(Obj, WriterMovesUnmaterialledFacesFirstAndValidates) {
  const std::string dir = ::testing::TempDir() + "/p3d_obj_writer";
  make_directories(dir);
  ObjModel m = sample_model();
  std::swap(m.faces[0], m.faces[3]);  // material 1, 0, 0, -1
  write_obj(dir + "/a.obj", m, "a.mtl");
  const ObjModel back = read_obj(dir + "/a.obj");
  ASSERT_EQ(back.faces.size(), 4u);
  EXPECT_EQ(back.faces[0].material, -1);
  EXPECT_EQ(back.faces[0].v, m.faces[3].v);
  EXPECT_EQ(back.faces[1].material, 1);
  EXPECT_EQ(back.faces[1].v, m.faces[0].v);

  ObjModel bad = sample_model();
  bad.faces[2].vn[1] = 2;
  try {
    write_obj(dir + "/b.obj", bad, "b.mtl");
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("b.obj: face 2: normal index 2 out of range [0, 2)"));
  }
  EXPECT_FALSE(std::filesystem::exists(dir + "/b.obj"));
  bad = sample_model();
  bad.materials[1].name = "wood grain";
  EXPECT_THROW(write_obj(dir + "/b.obj", bad, "b.mtl"), InputError);
  EXPECT_THROW(write_obj(dir + "/b.obj", sample_model(), ""), InputError);
  EXPECT_THROW(write_obj(dir + "/b.obj", sample_model(), "my file.mtl"), InputError);
  // No materials and no MTL name: a plain OBJ.
  ObjModel plain = sample_model();
  plain.materials.clear();
  for (auto& f : plain.faces) f.material = -1;
  write_obj(dir + "/c.obj", plain, "");
  const ObjModel c = read_obj(dir + "/c.obj");
  EXPECT_EQ(c.faces.size(), 4u);
  EXPECT_TRUE(c.materials.empty());
}

TEST(Obj, ToMeshSharesVerticesAndSplitsOnNormalsAndMaterials) {
  const std::string base = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 -1\n";
  // Shared corners stay shared without normals/materials.
  const Mesh a = to_mesh(parse(base + "f 1 2 3 4\n"));
  EXPECT_EQ(a.positions.size(), 4u);
  EXPECT_EQ(a.faces, (std::vector<I3>{{0, 1, 2}, {0, 2, 3}}));
  EXPECT_TRUE(a.normals.empty());
  EXPECT_TRUE(a.colors.empty());
  // Different normals at the same position split vertices.
  const Mesh b = to_mesh(parse(base + "f 1//1 2//1 3//1\nf 1//2 3//2 4//2\n"));
  EXPECT_EQ(b.positions.size(), 6u);
  EXPECT_EQ(b.faces, (std::vector<I3>{{0, 1, 2}, {3, 4, 5}}));
  ASSERT_EQ(b.normals.size(), 6u);
  EXPECT_EQ(b.normals[0], (F3{0, 0, 1}));
  EXPECT_EQ(b.normals[3], (F3{0, 0, -1}));
  EXPECT_EQ(b.positions[3], (F3{0, 0, 0}));
  // Materials give colours; faces without material get the default grey.
  std::map<std::string, std::string> files = {{"m.mtl", "newmtl r\nKd 1 0 0\n"}};
  const Mesh c = to_mesh(parse_obj(base + "mtllib m.mtl\nf 1 2 3\nusemtl r\nf 1 3 4\n", "t.obj",
                                   [&](const std::string& f) { return files.at(f); }));
  EXPECT_EQ(c.positions.size(), 6u);
  ASSERT_EQ(c.colors.size(), 6u);
  EXPECT_EQ(c.colors[0], (std::array<uint8_t, 3>{204, 204, 204}));
  EXPECT_EQ(c.colors[3], (std::array<uint8_t, 3>{255, 0, 0}));
  EXPECT_EQ(c.faces, (std::vector<I3>{{0, 1, 2}, {3, 4, 5}}));
  // A model without faces is a point cloud of all positions.
  const Mesh d = to_mesh(parse("v 1 2 3\nv 4 5 6\n"));
  EXPECT_EQ(d.positions.size(), 2u);
  EXPECT_TRUE(d.faces.empty());
  // Bad indices in a hand-built model.
  ObjModel bad = parse(base + "f 1 2 3\n");
  bad.faces[0].v[2] = 9;
  try {
    to_mesh(bad);
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("obj model: face 0: position index 9 out of range [0, 4)"));
  }
}

}  // namespace
}  // namespace p3d::io
