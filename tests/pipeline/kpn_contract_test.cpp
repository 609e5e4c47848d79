// The loss (pipeline/kpn_loss.h) and the proposal decoder (pose/proposals.h) must agree on
// the KPN output contract: decoding the output that meets the loss's targets exactly gives
// back the ground-truth keypoints, and the responsible cell is the one the pose library's
// own targets name.
#include <gtest/gtest.h>

#include <cmath>

#include "pipeline/kpn_loss.h"
#include "pose/proposals.h"

namespace cullnet::pipeline {
namespace {

TEST(KpnContract, DecodingInvertsTheLossTargets) {
  const int n_kp = 3, classes = 2, C = 2 * n_kp + 1 + classes, G = 8, S = 128;
  KpnInstance inst;
  inst.keypoints.resize(2, n_kp);
  inst.keypoints << 37.3, 20.0, 55.5, 90.2, 80.0, 101.7;
  inst.class_id = 1;
  nn::Tensor out({1, C, G, G});
  KpnLossOptions o;
  o.keypoints = n_kp;
  const KpnScaleTargets t = KpnLoss(o).build_targets(out, {{inst}}, S);
  ASSERT_EQ(t.cells.size(), 1u);
  const auto& c = t.cells[0];
  const pose::ScaleTargets pt = pose::make_scale_targets(inst.keypoints, 1, G, G, S, S);
  ASSERT_TRUE(pt.has_cell);
  EXPECT_EQ(pt.cell_i, c.i);
  EXPECT_EQ(pt.cell_j, c.j);
  for (int m = 0; m < 2 * n_kp; ++m) {
    EXPECT_NEAR(pt.offsets(m % 2, m / 2), c.offsets[m], 1e-12);
    const double v = c.offsets[m];
    out.at(0, m, c.i, c.j) = static_cast<float>(m < 2 ? std::log(v / (1 - v)) : v);
  }
  const pose::KpnLayout layout{n_kp, classes};
  const Eigen::Matrix2Xd decoded = pose::decode_cell(
      {out.data(), G, G}, layout, static_cast<int>(c.i), static_cast<int>(c.j), S, S);
  EXPECT_LT((decoded - inst.keypoints).cwiseAbs().maxCoeff(), 1e-4);
}

}  // namespace
}  // namespace cullnet::pipeline
