#include "pose/metrics.h"

#include <cmath>
#include <nanoflann.hpp>
#include <stdexcept>
#include <string>

#include "pose/rotation.h"

namespace cullnet::pose {

namespace {

void check_vertices(const Eigen::Matrix3Xd& X, const char* who) {
  if (X.cols() == 0) throw std::invalid_argument(std::string(who) + ": no vertices");
  if (!X.allFinite()) throw std::invalid_argument(std::string(who) + ": non-finite vertex");
}

// nanoflann dataset adaptor over the columns of a (3, V) matrix.
struct Columns {
  const Eigen::Matrix3Xd* X;
  size_t kdtree_get_point_count() const { return static_cast<size_t>(X->cols()); }
  double kdtree_get_pt(size_t i, size_t d) const {
    return (*X)(static_cast<Eigen::Index>(d), static_cast<Eigen::Index>(i));
  }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const {
    return false;
  }
};

}  // namespace

double reprojection_error_2d(const Intrinsics& K, const Eigen::Matrix3Xd& vertices,
                             const Pose& estimate, const Pose& truth) {
  check_vertices(vertices, "reprojection_error_2d");
  const Eigen::Matrix2Xd a = project(K, estimate, vertices);
  const Eigen::Matrix2Xd b = project(K, truth, vertices);
  return (a - b).colwise().norm().mean();
}

double add_error(const Eigen::Matrix3Xd& vertices, const Pose& estimate, const Pose& truth) {
  check_vertices(vertices, "add_error");
  const Eigen::Matrix3Xd d = ((estimate.R - truth.R) * vertices).colwise() + (estimate.t - truth.t);
  return d.colwise().norm().mean();
}

bool within_5cm_5deg(const Pose& estimate, const Pose& truth) {
  return (estimate.t - truth.t).norm() < 0.05 &&
         rotation_angle(estimate.R, truth.R) < 5.0 * M_PI / 180.0;
}

struct AdiMetric::Tree {
  using Index = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, Columns>,
                                                    Columns, 3>;
  Columns columns;
  Index index;
  explicit Tree(const Eigen::Matrix3Xd* X)
      : columns{X}, index(3, columns, nanoflann::KDTreeSingleIndexAdaptorParams(10)) {
    index.buildIndex();
  }
};

AdiMetric::AdiMetric(const Eigen::Matrix3Xd& vertices) : vertices_(vertices) {
  check_vertices(vertices_, "AdiMetric");
  tree_ = std::make_unique<Tree>(&vertices_);
}
AdiMetric::~AdiMetric() = default;
AdiMetric::AdiMetric(AdiMetric&& other) noexcept
    : vertices_(std::move(other.vertices_)), tree_(std::move(other.tree_)) {
  if (tree_) tree_->columns.X = &vertices_;  // the adaptor points at our own copy
}
AdiMetric& AdiMetric::operator=(AdiMetric&& other) noexcept {
  vertices_ = std::move(other.vertices_);
  tree_ = std::move(other.tree_);
  if (tree_) tree_->columns.X = &vertices_;
  return *this;
}

double AdiMetric::operator()(const Pose& estimate, const Pose& truth) const {
  // q_i = R_e^T (R_g X_i + t_g - t_e): ground-truth vertices in the estimate's model frame.
  const Eigen::Matrix3d A = estimate.R.transpose() * truth.R;
  const Eigen::Vector3d b = estimate.R.transpose() * (truth.t - estimate.t);
  double sum = 0;
  for (Eigen::Index i = 0; i < vertices_.cols(); ++i) {
    const Eigen::Vector3d q = A * vertices_.col(i) + b;
    unsigned index = 0;
    double d2 = 0;
    tree_->index.knnSearch(q.data(), 1, &index, &d2);
    sum += std::sqrt(d2);
  }
  return sum / static_cast<double>(vertices_.cols());
}

double adi_error_reference(const Eigen::Matrix3Xd& vertices, const Pose& estimate,
                           const Pose& truth) {
  check_vertices(vertices, "adi_error_reference");
  const Eigen::Matrix3Xd E = (estimate.R * vertices).colwise() + estimate.t;
  const Eigen::Matrix3Xd G = (truth.R * vertices).colwise() + truth.t;
  double sum = 0;
  for (Eigen::Index i = 0; i < G.cols(); ++i) {
    sum += std::sqrt((E.colwise() - G.col(i)).colwise().squaredNorm().minCoeff());
  }
  return sum / static_cast<double>(G.cols());
}

double accuracy_at(const std::vector<double>& errors, double threshold) {
  if (errors.empty()) return 0.0;
  size_t hits = 0;
  for (double e : errors) hits += e < threshold;
  return static_cast<double>(hits) / static_cast<double>(errors.size());
}

AccuracyCurve accuracy_curve(const std::vector<double>& errors, double max_threshold, int steps) {
  if (steps <= 0 || !(max_threshold > 0)) {
    throw std::invalid_argument("accuracy_curve: steps and max_threshold must be positive");
  }
  AccuracyCurve c;
  for (int s = 0; s <= steps; ++s) {
    const double th = max_threshold * s / steps;
    c.thresholds.push_back(th);
    c.accuracy.push_back(accuracy_at(errors, th));
  }
  return c;
}

AccuracyCurve accuracy_curve_2d(const std::vector<double>& errors_px) {
  return accuracy_curve(errors_px, 40.0, 40);
}

AccuracyCurve accuracy_curve_add(const std::vector<double>& errors_m, double diameter) {
  if (!(diameter > 0)) throw std::invalid_argument("accuracy_curve_add: diameter must be > 0");
  return accuracy_curve(errors_m, 0.5 * diameter, 50);
}

}  // namespace cullnet::pose
