#include "render/primitives.h"

#include <cmath>
#include <map>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace cullnet::render {

pose::Mesh make_box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  if (!(lo.array() < hi.array()).all()) throw std::invalid_argument("make_box: need lo < hi");
  pose::Mesh m;
  m.vertices.resize(3, 8);
  // Vertex j = (j&4 ? hi.x : lo.x, j&2 ? hi.y : lo.y, j&1 ? hi.z : lo.z), the corner
  // order of pose/keypoints.h.
  for (int j = 0; j < 8; ++j)
    m.vertices.col(j) << (j & 4 ? hi.x() : lo.x()), (j & 2 ? hi.y() : lo.y()),
        (j & 1 ? hi.z() : lo.z());
  // Two triangles per face, counter-clockwise seen from outside.
  const int faces[6][4] = {{0, 1, 3, 2}, {4, 6, 7, 5}, {0, 4, 5, 1},
                           {2, 3, 7, 6}, {0, 2, 6, 4}, {1, 5, 7, 3}};
  m.triangles.resize(3, 12);
  for (int f = 0; f < 6; ++f) {
    const int* q = faces[f];
    m.triangles.col(2 * f) << q[0], q[1], q[2];
    m.triangles.col(2 * f + 1) << q[0], q[2], q[3];
  }
  return m;
}

pose::Mesh make_grid_quad(double hx, double hy, int nx, int ny) {
  if (hx <= 0 || hy <= 0 || nx < 1 || ny < 1)
    throw std::invalid_argument("make_grid_quad: need positive sizes and cell counts, got " +
                                std::to_string(nx) + " x " + std::to_string(ny));
  pose::Mesh m;
  m.vertices.resize(3, (nx + 1) * (ny + 1));
  for (int j = 0; j <= ny; ++j)
    for (int i = 0; i <= nx; ++i)
      m.vertices.col(j * (nx + 1) + i) << -hx + 2 * hx * i / nx, -hy + 2 * hy * j / ny, 0.0;
  m.triangles.resize(3, 2 * nx * ny);
  int t = 0;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const int a = j * (nx + 1) + i, b = a + 1, c = a + nx + 1, d = c + 1;
      // Seen from -z (x right, y down in the image), a b d c runs counter-clockwise.
      m.triangles.col(t++) << a, d, b;
      m.triangles.col(t++) << a, c, d;
    }
  return m;
}

pose::Mesh make_icosphere(double radius, int subdivisions) {
  if (radius <= 0 || subdivisions < 0 || subdivisions > 8)
    throw std::invalid_argument("make_icosphere: need radius > 0 and 0 <= subdivisions <= 8");
  const double p = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<Eigen::Vector3d> v = {{-1, p, 0}, {1, p, 0}, {-1, -p, 0}, {1, -p, 0},
                                    {0, -1, p}, {0, 1, p}, {0, -1, -p}, {0, 1, -p},
                                    {p, 0, -1}, {p, 0, 1}, {-p, 0, -1}, {-p, 0, 1}};
  std::vector<Eigen::Vector3i> f = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11},
                                    {1, 5, 9},  {5, 11, 4}, {11, 10, 2}, {10, 7, 6}, {7, 1, 8},
                                    {3, 9, 4},  {3, 4, 2},  {3, 2, 6},   {3, 6, 8},  {3, 8, 9},
                                    {4, 9, 5},  {2, 4, 11}, {6, 2, 10},  {8, 6, 7},  {9, 8, 1}};
  for (auto& x : v) x.normalize();
  for (int s = 0; s < subdivisions; ++s) {
    std::map<std::pair<int, int>, int> midpoint;
    auto mid = [&](int a, int b) {
      const std::pair<int, int> key(std::min(a, b), std::max(a, b));
      auto it = midpoint.find(key);
      if (it != midpoint.end()) return it->second;
      v.push_back((v[a] + v[b]).normalized());
      midpoint.emplace(key, static_cast<int>(v.size()) - 1);
      return static_cast<int>(v.size()) - 1;
    };
    std::vector<Eigen::Vector3i> g;
    g.reserve(f.size() * 4);
    for (const auto& t : f) {
      const int a = mid(t[0], t[1]), b = mid(t[1], t[2]), c = mid(t[2], t[0]);
      g.emplace_back(t[0], a, c);
      g.emplace_back(t[1], b, a);
      g.emplace_back(t[2], c, b);
      g.emplace_back(a, b, c);
    }
    f.swap(g);
  }
  pose::Mesh m;
  m.vertices.resize(3, static_cast<Eigen::Index>(v.size()));
  for (size_t i = 0; i < v.size(); ++i)
    m.vertices.col(static_cast<Eigen::Index>(i)) = radius * v[i];
  m.triangles.resize(3, static_cast<Eigen::Index>(f.size()));
  for (size_t i = 0; i < f.size(); ++i) m.triangles.col(static_cast<Eigen::Index>(i)) = f[i];
  return m;
}

}  // namespace cullnet::render
