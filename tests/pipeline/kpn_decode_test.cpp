#include "pipeline/kpn_decode.h"

#include <gtest/gtest.h>

#include <cmath>

#include "pipeline/kpn_loss.h"

namespace cullnet::pipeline {
namespace {

// Whatever the loss takes as the target offsets of a responsible cell, decoding that
// cell's output gives back the ground-truth keypoints: loss and decoder agree on the
// parameterisation.
TEST(KpnDecode, InvertsTheLossTargets) {
  const int64_t n_kp = 3, classes = 2, C = 2 * n_kp + 1 + classes, G = 8, S = 128;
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
  for (int64_t m = 0; m < 2 * n_kp; ++m) {
    const double v = c.offsets[m];
    out.at(0, m, c.i, c.j) = static_cast<float>(m < 2 ? std::log(v / (1 - v)) : v);
  }
  out.at(0, 2 * n_kp + 1 + 1, c.i, c.j) = 5;  // class 1
  const KpnProposal p = decode_cell(out, 0, n_kp, S, c.i, c.j);
  EXPECT_LT((p.keypoints - inst.keypoints).cwiseAbs().maxCoeff(), 1e-4);
  EXPECT_EQ(p.class_id, 1);
  EXPECT_NEAR(p.confidence, 0.5, 1e-12);
  EXPECT_NEAR(p.class_probability, std::exp(5.0) / (1 + std::exp(5.0)), 1e-6);
}

TEST(KpnDecode, TopKOverAllScalesByConfidence) {
  const int64_t n_kp = 2, C = 2 * n_kp + 1 + 2, S = 64;
  nn::Tensor o0({2, C, 2, 2}), o1({2, C, 4, 4}), o2({2, C, 8, 8});
  for (nn::Tensor* t : {&o0, &o1, &o2}) t->fill(-3);
  o1.at(1, 2 * n_kp, 3, 1) = 4;      // best, image 1
  o2.at(1, 2 * n_kp, 5, 6) = 2;      // second
  o0.at(1, 2 * n_kp, 0, 1) = 1;      // third
  o2.at(0, 2 * n_kp, 0, 0) = 9;      // image 0: must not appear for image 1
  o0.at(1, 2 * n_kp + 2, 0, 1) = 3;  // cell of the third proposal votes class 1
  const auto top = decode_top_k({&o0, &o1, &o2}, 1, n_kp, S, 3);
  ASSERT_EQ(top.size(), 3u);
  EXPECT_EQ(top[0].scale, 1);
  EXPECT_EQ(top[0].row, 3);
  EXPECT_EQ(top[0].col, 1);
  EXPECT_EQ(top[1].scale, 2);
  EXPECT_EQ(top[2].scale, 0);
  EXPECT_GT(top[0].confidence, top[1].confidence);
  EXPECT_EQ(decode_top_k({&o0, &o1, &o2}, 1, n_kp, S, 0).size(), 4u + 16 + 64);
  const auto cls1 = decode_top_k({&o0, &o1, &o2}, 1, n_kp, S, 1, 1);
  ASSERT_EQ(cls1.size(), 1u);
  EXPECT_EQ(cls1[0].scale, 0);
  EXPECT_THROW(decode_top_k({&o0, &o1, &o2}, 2, n_kp, S, 1), nn::ShapeError);
  EXPECT_THROW(decode_top_k({&o0, &o1, &o2}, 0, 4, S, 1), nn::ShapeError);
}

}  // namespace
}  // namespace cullnet::pipeline
