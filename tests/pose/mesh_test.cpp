#include "pose/mesh.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "pose/model_info.h"

namespace cullnet::pose {
namespace {

std::string temp_path(const std::string& name) {
  return (std::filesystem::temp_directory_path() / ("cullnet_mesh_test_" + name)).string();
}

TEST(Mesh, PlyWithVertexColoursAndScale) {
  const std::string path = temp_path("colored.ply");
  std::ofstream(path) << "ply\nformat ascii 1.0\nelement vertex 4\n"
                         "property float x\nproperty float y\nproperty float z\n"
                         "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                         "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
                         "0 0 0 255 0 0\n100 0 0 0 255 0\n100 50 0 0 0 255\n0 50 20 255 255 0\n"
                         "3 0 1 2\n3 0 2 3\n";
  const Mesh m = load_mesh(path, 0.001);  // millimetres -> metres
  std::filesystem::remove(path);
  ASSERT_EQ(m.vertices.cols(), 4);
  ASSERT_EQ(m.triangles.cols(), 2);
  ASSERT_EQ(m.colors.cols(), 4);
  const ModelInfo info = compute_model_info(m);
  EXPECT_NEAR(info.box_max.x(), 0.1, 1e-9);
  EXPECT_NEAR(info.box_max.y(), 0.05, 1e-9);
  EXPECT_NEAR(info.box_max.z(), 0.02, 1e-9);
  // Find the red vertex at the origin and the blue one at (0.1, 0.05, 0).
  for (Eigen::Index v = 0; v < 4; ++v) {
    if (m.vertices.col(v).norm() < 1e-9) {
      EXPECT_EQ(m.colors.col(v), Eigen::Vector3f(1, 0, 0));
    }
    if ((m.vertices.col(v) - Eigen::Vector3d(0.1, 0.05, 0)).norm() < 1e-9) {
      EXPECT_EQ(m.colors.col(v), Eigen::Vector3f(0, 0, 1));
    }
  }
  EXPECT_GE(m.triangles.minCoeff(), 0);
  EXPECT_LT(m.triangles.maxCoeff(), 4);
}

TEST(Mesh, ObjSubMeshesMergedQuadsTriangulatedNoColours) {
  const std::string path = temp_path("two.obj");
  std::ofstream(path) << "o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
                         "o b\nv 0 0 2\nv 1 0 2\nv 0 1 2\nf 5 6 7\n";
  const Mesh m = load_mesh(path);
  std::filesystem::remove(path);
  EXPECT_EQ(m.triangles.cols(), 3);  // quad -> 2 triangles, plus 1
  EXPECT_EQ(m.colors.cols(), 0);
  EXPECT_NEAR(m.vertices.row(2).maxCoeff(), 2.0, 1e-12);
  EXPECT_LT(m.triangles.maxCoeff(), m.vertices.cols());
}

TEST(Mesh, BadInputThrowsNamingTheFile) {
  const std::string missing = temp_path("missing.ply");
  try {
    load_mesh(missing);
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(missing), std::string::npos) << e.what();
  }
  const std::string junk = temp_path("junk.ply");
  std::ofstream(junk) << "this is not a mesh\n";
  EXPECT_THROW(load_mesh(junk), std::runtime_error);
  std::filesystem::remove(junk);
  EXPECT_THROW(load_mesh(junk, -1.0), std::invalid_argument);
}

// Only the formats assimp is asked for reach it: a valid OBJ under another name, or
// without an extension, is refused naming the name; the same text as .OBJ loads.
TEST(Mesh, UnclaimedExtensionsNeverReachAssimp) {
  const std::string text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
  for (const std::string name : {"tri.xyz", "tri", "dir.obj/tri", "tri.objx"}) {
    const std::string path = temp_path(name);
    std::filesystem::create_directories(std::filesystem::path(path).parent_path());
    std::ofstream(path) << text;
    try {
      load_mesh(path);
      FAIL() << name << " was read";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find("unsupported mesh format"), std::string::npos)
          << e.what();
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
    }
    std::filesystem::remove(path);
  }
  std::filesystem::remove_all(temp_path("dir.obj"));
  const std::string upper = temp_path("tri.OBJ");
  std::ofstream(upper) << text;
  EXPECT_EQ(load_mesh(upper).triangles.cols(), 1);
  std::filesystem::remove(upper);
}

// fuzz_mesh's regression input (tests/fuzz/regressions/mesh/): a quad naming vertices
// 6..8 of a file that has 5. Whatever assimp makes of it, load_mesh either refuses it
// naming the file or returns only indices of vertices it has.
TEST(Mesh, FacesBeyondTheVerticesNeverReachTheMesh) {
  const std::string path = temp_path("beyond.obj");
  std::ofstream(path) << "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\n"
                         "f 2 3 4\no quad\nv 0 1 2\nf 5 6 7 8\n";
  try {
    const Mesh m = load_mesh(path);
    EXPECT_GE(m.triangles.minCoeff(), 0);
    EXPECT_LT(m.triangles.maxCoeff(), m.vertices.cols());
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  std::filesystem::remove(path);
}

// fuzz_mesh's finding (tests/fuzz/regressions/mesh/): assimp never returned on a PLY
// header without end_header; PLY files now go to read_ply, which refuses it.
TEST(Mesh, PlyWithoutEndHeaderIsRefused) {
  const std::string path = temp_path("no_end.ply");
  for (const char* tail : {"", "element facend_header\n"}) {
    std::ofstream(path) << "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                        << tail << "0\n";
    try {
      load_mesh(path);
      FAIL() << "no exception";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find("read_ply: '" + path + "': header line 5: "),
                std::string::npos)
          << e.what();
    }
  }
  std::filesystem::remove(path);
}

// An OBJ read by assimp in its child process: the same mesh as in this process, and
// assimp's own error (an empty file) comes back naming the file.
TEST(Mesh, AssimpInAChildProcessGivesTheSameMesh) {
  const std::string path = temp_path("child.obj");
  std::ofstream(path) << "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 2\nf 1 2 3 4\nf 1 3 4\n";
  const Mesh child = load_mesh(path, 0.5);
  const Mesh here = load_mesh(path, 0.5, MeshLoadOptions{false});
  ASSERT_EQ(child.vertices.cols(), 4);
  ASSERT_EQ(child.triangles.cols(), 3);  // the quad as a fan of two, and the triangle
  EXPECT_EQ(child.vertices, here.vertices);
  EXPECT_EQ(child.triangles, here.triangles);
  EXPECT_DOUBLE_EQ(child.vertices(2, 3), 1.0);
  std::ofstream(path, std::ios::trunc) << "";
  try {
    load_mesh(path);
    FAIL() << "an empty OBJ was read";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  std::filesystem::remove(path);
}

TEST(Mesh, Glmark2ModelsWhenInstalled) {
  const std::string dir = "/usr/share/glmark2/models/";
  int loaded = 0;
  for (const char* name : {"cat.3ds", "horse.3ds", "bunny.obj"}) {
    if (!std::filesystem::exists(dir + name)) continue;
    const Mesh m = load_mesh(dir + name);
    EXPECT_GT(m.vertices.cols(), 100) << name;
    EXPECT_GT(m.triangles.cols(), 100) << name;
    EXPECT_TRUE(m.vertices.allFinite()) << name;
    EXPECT_LT(m.triangles.maxCoeff(), m.vertices.cols()) << name;
    EXPECT_GT(compute_model_info(m).diameter, 0) << name;
    // assimp ran in a child process; in this one it gives the same mesh, bit for bit.
    const Mesh here = load_mesh(dir + name, 1.0, MeshLoadOptions{false});
    EXPECT_EQ(here.vertices, m.vertices) << name;
    EXPECT_EQ(here.triangles, m.triangles) << name;
    ASSERT_EQ(here.colors.cols(), m.colors.cols()) << name;
    EXPECT_EQ(here.colors, m.colors) << name;
    ++loaded;
  }
  if (loaded == 0) GTEST_SKIP() << "glmark2-data not installed";
}

}  // namespace
}  // namespace cullnet::pose
