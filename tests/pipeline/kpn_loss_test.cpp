#include "pipeline/kpn_loss.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "nn/gradcheck.h"

namespace cullnet::pipeline {
namespace {

constexpr int64_t kKeypoints = 3, kClasses = 3, kC = 2 * kKeypoints + 1 + kClasses;
constexpr int64_t kInput = 64;  // grids 2, 4, 8

std::vector<std::vector<KpnInstance>> make_instances(uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(2, kInput - 2), d(-6, 6);
  std::vector<std::vector<KpnInstance>> all(2);
  for (int n = 0; n < 2; ++n) {
    for (int m = 0; m < n + 1; ++m) {  // image 0: one object, image 1: two
      KpnInstance inst;
      inst.keypoints.resize(2, kKeypoints);
      inst.keypoints(0, 0) = u(rng), inst.keypoints(1, 0) = u(rng);
      for (int k = 1; k < kKeypoints; ++k) {
        inst.keypoints(0, k) = inst.keypoints(0, 0) + d(rng);
        inst.keypoints(1, k) = inst.keypoints(1, 0) + d(rng);
      }
      inst.class_id = (n + m) % kClasses;
      all[n].push_back(inst);
    }
  }
  return all;
}

nn::Tensor random_output(int64_t G, uint32_t seed) {
  nn::Tensor t({2, kC, G, G});
  const auto v = test::random_floats(static_cast<size_t>(t.numel()), seed, -2, 2);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = v[static_cast<size_t>(i)];
  return t;
}

KpnLossOptions options(int stage) {
  KpnLossOptions o;
  o.keypoints = kKeypoints;
  o.stage = stage;
  o.lambda_obj = 5, o.lambda_noobj = 0.7, o.lambda_pt = 1.3, o.lambda_id = 0.9;
  o.d_th = 20;  // so that some predictions have a non-zero target confidence
  return o;
}

// dL/d(out) of one scale against a double-precision central difference, the targets
// built from `out` and then held fixed (they are detached, as in training).
void expect_gradient_matches(const KpnLoss& loss, const nn::Tensor& out,
                             const std::vector<std::vector<KpnInstance>>& instances) {
  const int64_t G = out.h();
  const KpnScaleTargets targets = loss.build_targets(out, instances, kInput);
  ASSERT_FALSE(targets.cells.empty());
  std::vector<float> analytic(static_cast<size_t>(out.numel()));
  kpn_scale_loss<float>(out.data(), 2, kC, G, kKeypoints, targets, loss.options(), analytic.data(),
                        nullptr);
  auto f = [&](const std::vector<double>& theta) {
    return kpn_scale_loss<double>(theta.data(), 2, kC, G, kKeypoints, targets, loss.options(),
                                  nullptr, nullptr);
  };
  const auto r = test::check_gradient(
      f, test::to_double(out.data(), static_cast<size_t>(out.numel())), analytic, 1e-5);
  EXPECT_LT(r.relative(), 1e-4) << "max abs error " << r.max_abs_error;
  EXPECT_GT(r.max_numeric, 1e-3);
}

// The gradient of the loss w.r.t. the raw network outputs, per scale and per
// stage, against a double-precision central difference with the targets held
// fixed.
TEST(KpnLoss, GradientMatchesFiniteDifferences) {
  const auto instances = make_instances(7);
  for (int stage : {1, 2}) {
    KpnLoss loss(options(stage));
    for (int64_t G : {2, 4, 8}) {
      SCOPED_TRACE("stage " + std::to_string(stage) + " grid " + std::to_string(G));
      expect_gradient_matches(loss, random_output(G, static_cast<uint32_t>(G * 10 + stage)),
                              instances);
    }
  }
}

// The paper's eq. 6 (no-object cells target eq. 1 of their own keypoints): the gradient
// check in double, and the targets themselves.
TEST(KpnLoss, PaperConfidenceTargetGradientMatchesFiniteDifferences) {
  const auto instances = make_instances(11);
  KpnLossOptions o = options(2);
  o.noobj_target = KpnConfidenceTarget::kPaper;
  o.d_th = 40;
  KpnLoss loss(o);
  for (int64_t G : {2, 4, 8}) {
    SCOPED_TRACE("grid " + std::to_string(G));
    const nn::Tensor out = random_output(G, static_cast<uint32_t>(G * 17));
    EXPECT_EQ(loss.build_targets(out, instances, kInput).noobj_confidence.size(),
              static_cast<size_t>(2 * G * G));
    expect_gradient_matches(loss, out, instances);
  }
}

// A confident no-object cell whose keypoints mostly sit on the object: under the paper's
// loss its target is eq. 1 of them (2/3 here), under ours 0.
TEST(KpnLoss, PaperConfidenceTargetOfANoObjectCellOnTheObject) {
  const int64_t G = 4, cell = kInput / G;
  KpnInstance inst;
  inst.keypoints.resize(2, kKeypoints);
  inst.keypoints << 2.5 * cell, 3.0 * cell, 1.0 * cell, 1.25 * cell, 0.5 * cell, 2.0 * cell;
  inst.class_id = 0;
  nn::Tensor out({1, kC, G, G});
  out.fill(-30);
  // Cell (0, 0), not responsible, predicts keypoints 1 and 2 exactly, confidence ~ 1.
  auto at = [&](int64_t ch) -> float& { return out.at(0, ch, 0, 0); };
  at(0) = 30.f, at(1) = 30.f;  // sigmoid ~ 1: centre at (1, 1) grid units, not 2.5: off
  at(2) = 3.0f, at(3) = 0.5f, at(4) = 1.0f, at(5) = 2.0f;
  at(2 * kKeypoints) = 30.f;
  KpnLossOptions paper = options(2), zero = options(2);
  paper.noobj_target = KpnConfidenceTarget::kPaper;
  KpnLoss lp(paper), lz(zero);
  KpnLossTerms tp, tz;
  kpn_scale_loss<float>(out.data(), 1, kC, G, kKeypoints, lp.build_targets(out, {{inst}}, kInput),
                        paper, nullptr, &tp);
  kpn_scale_loss<float>(out.data(), 1, kC, G, kKeypoints, lz.build_targets(out, {{inst}}, kInput),
                        zero, nullptr, &tz);
  // Under ours the confident cell (0, 0) costs (1 - 0)^2 / |B|; under the paper's far less:
  // two of its three keypoints are exact, so its target is 2/3 (d_th 20 px).
  EXPECT_NEAR(tz.noobj, 1.0 / 15, 1e-4);
  EXPECT_LT(tp.noobj, 0.5 * tz.noobj);
  EXPECT_GT(tp.noobj, (1.0 / 9) / 15);  // at least (1 - 2/3)^2 / |B|
}

TEST(KpnLoss, StageOneIgnoresConfidence) {
  const auto instances = make_instances(3);
  nn::Tensor o0 = random_output(2, 1), o1 = random_output(4, 2), o2 = random_output(8, 3);
  KpnLoss loss(options(1));
  const auto t1 = loss.compute({&o0, &o1, &o2}, instances, kInput);
  for (int s = 0; s < 3; ++s) {
    const nn::Tensor& g = loss.gradients()[s];
    const int64_t G = g.h();
    for (int64_t n = 0; n < 2; ++n)
      for (int64_t p = 0; p < G * G; ++p) EXPECT_EQ(g[(n * kC + 2 * kKeypoints) * G * G + p], 0.f);
  }
  EXPECT_NEAR(t1.total, 1.3 * t1.keypoints + 0.9 * t1.id, 1e-9);
  loss.set_stage(2);
  const auto t2 = loss.compute({&o0, &o1, &o2}, instances, kInput);
  EXPECT_NEAR(t2.total, t1.total + 5 * t2.obj + 0.7 * t2.noobj, 1e-6);
  EXPECT_GT(t2.noobj, 0);
  // 3 objects x 3 scales, less the cells two objects share on the coarse grids.
  size_t cells = 0;
  for (const auto& t : loss.targets()) cells += t.cells.size();
  EXPECT_EQ(t2.responsible, static_cast<int64_t>(cells));
  EXPECT_EQ(loss.targets()[2].cells.size(), 3u);  // distinct on the 8x8 grid
}

// A hand-built case: one object at the centre of cell (1, 2) of a 4x4 grid with
// offsets the output reproduces exactly, a confident correct class and zero
// confidence elsewhere.
TEST(KpnLoss, PerfectPredictionHasOnlyTheConfidenceTerm) {
  const int64_t G = 4, cell = kInput / G;
  KpnInstance inst;
  inst.keypoints.resize(2, kKeypoints);
  inst.keypoints << 2.5 * cell, 3.0 * cell, 1.0 * cell,  // u
      1.25 * cell, 0.5 * cell, 2.0 * cell;               // v
  inst.class_id = 1;
  nn::Tensor out({1, kC, G, G});
  out.fill(-30);  // sigmoid ~ 0: no-object confidence ~ 0, and class scores tiny
  auto at = [&](int64_t ch) -> float& { return out.at(0, ch, 1, 2); };
  at(0) = 0.f;                      // sigmoid(0) = 0.5 = 2.5 - 2
  at(1) = std::log(0.25f / 0.75f);  // sigmoid = 0.25 = 1.25 - 1
  at(2) = 1.0f, at(3) = -0.5f;      // 3.0 - 2, 0.5 - 1
  at(4) = -1.0f, at(5) = 1.0f;      // 1.0 - 2, 2.0 - 1
  at(2 * kKeypoints) = 30.f;        // confidence ~ 1 = c^ of an exact prediction
  at(2 * kKeypoints + 2) = 30.f;    // class 1
  KpnLossOptions o = options(2);
  KpnLoss loss(o);
  const KpnScaleTargets t = loss.build_targets(out, {{inst}}, kInput);
  ASSERT_EQ(t.cells.size(), 1u);
  EXPECT_EQ(t.cells[0].i, 1);
  EXPECT_EQ(t.cells[0].j, 2);
  EXPECT_NEAR(t.cells[0].confidence, 1.0, 1e-6);
  KpnLossTerms terms;
  kpn_scale_loss<float>(out.data(), 1, kC, G, kKeypoints, t, o, nullptr, &terms);
  EXPECT_NEAR(terms.keypoints, 0, 1e-10);
  EXPECT_NEAR(terms.obj, 0, 1e-10);
  EXPECT_NEAR(terms.noobj, 0, 1e-10);
  EXPECT_NEAR(terms.id, 0, 1e-10);
  // Move keypoint 2 by one grid unit in x: L_pt = 1 exactly.
  at(4) += 1.0f;
  KpnLossTerms moved;
  kpn_scale_loss<float>(out.data(), 1, kC, G, kKeypoints, t, o, nullptr, &moved);
  EXPECT_NEAR(moved.keypoints, 1.0, 1e-6);
}

// Neighbour cells (cell_radius 1, free centre offset): the gradient check, with the centre
// channels now linear.
TEST(KpnLoss, NeighbourCellsGradientMatchesFiniteDifferences) {
  const auto instances = make_instances(5);
  KpnLossOptions o = options(2);
  o.cell_radius = 1;
  o.sigmoid_centre = false;
  KpnLoss loss(o);
  for (int64_t G : {2, 4, 8}) {
    SCOPED_TRACE("grid " + std::to_string(G));
    expect_gradient_matches(loss, random_output(G, static_cast<uint32_t>(G * 23)), instances);
  }
}

// One object in cell (1, 2) of a 4x4 grid: with radius 1 the 3x3 block around it are object
// cells, each with offsets from its own corner (the centre's too, so outside [0, 1) for
// the neighbours); at the grid's edge the block is cut. The output reproducing cell (0, 1)'s
// targets with the linear centre has no keypoint error there.
TEST(KpnLoss, NeighbourCellsHaveTheirOwnOffsets) {
  const int64_t G = 4, cell = kInput / G;
  KpnInstance inst;
  inst.keypoints.resize(2, kKeypoints);
  inst.keypoints << 2.5 * cell, 3.0 * cell, 1.0 * cell, 1.25 * cell, 0.5 * cell, 2.0 * cell;
  KpnLossOptions o = options(2);
  o.cell_radius = 1;
  o.sigmoid_centre = false;
  nn::Tensor out({1, kC, G, G});
  out.fill(0);
  const KpnScaleTargets t = KpnLoss(o).build_targets(out, {{inst}}, kInput);
  ASSERT_EQ(t.cells.size(), 9u);
  const KpnScaleTargets::Cell* c01 = nullptr;
  for (const auto& c : t.cells) {
    EXPECT_LE(std::abs(c.i - 1), 1);
    EXPECT_LE(std::abs(c.j - 2), 1);
    EXPECT_NEAR(c.offsets[0], 2.5 - static_cast<double>(c.j), 1e-12);
    EXPECT_NEAR(c.offsets[1], 1.25 - static_cast<double>(c.i), 1e-12);
    EXPECT_NEAR(c.offsets[2], 3.0 - static_cast<double>(c.j), 1e-12);
    if (c.i == 0 && c.j == 1) c01 = &c;
  }
  ASSERT_NE(c01, nullptr);
  for (int64_t m = 0; m < 2 * kKeypoints; ++m)
    out.at(0, m, 0, 1) = static_cast<float>(c01->offsets[m]);
  const KpnScaleTargets t2 = KpnLoss(o).build_targets(out, {{inst}}, kInput);
  for (const auto& c : t2.cells) {
    if (c.i == 0 && c.j == 1) {
      EXPECT_NEAR(c.confidence, 1.0, 1e-6);  // its keypoints are exact
    }
  }
  // A grid of 2 cuts the block to the cells that exist.
  nn::Tensor small({1, kC, 2, 2});
  small.fill(0);
  EXPECT_EQ(KpnLoss(o).build_targets(small, {{inst}}, kInput).cells.size(), 4u);
  // Radius 0 keeps the paper's single responsible cell.
  o.cell_radius = 0;
  EXPECT_EQ(KpnLoss(o).build_targets(out, {{inst}}, kInput).cells.size(), 1u);
}

// Two objects one cell apart share neighbours: each shared cell goes to the nearer object,
// and each responsible cell keeps its own object.
TEST(KpnLoss, NeighbourCellOfTwoObjectsTakesTheNearer) {
  const int64_t G = 8, cell = kInput / G;
  auto object = [&](double x, double y, int cls) {
    KpnInstance inst;
    inst.keypoints.resize(2, kKeypoints);
    for (int k = 0; k < kKeypoints; ++k)
      inst.keypoints(0, k) = x * cell, inst.keypoints(1, k) = y * cell;
    inst.class_id = cls;
    return inst;
  };
  KpnLossOptions o = options(2);
  o.cell_radius = 1;
  o.sigmoid_centre = false;
  nn::Tensor out({1, kC, G, G});
  out.fill(0);
  // A in cell (3, 3) near its right edge, B in cell (3, 4) near its right edge too.
  const KpnScaleTargets t =
      KpnLoss(o).build_targets(out, {{object(3.9, 3.5, 0), object(4.9, 3.5, 1)}}, kInput);
  EXPECT_EQ(t.cells.size(), 12u);  // columns 2..5 of rows 2..4
  for (const auto& c : t.cells) {
    const int want = c.j <= 3 ? 0 : 1;  // cell (., 3) is A's own; (., 4) is B's own
    EXPECT_EQ(c.class_id, want) << "cell " << c.i << ", " << c.j;
  }
}

// Neighbour cells cannot be trained through the sigmoid centre: refused.
TEST(KpnLoss, NeighbourCellsNeedTheFreeCentre) {
  KpnLossOptions o = options(2);
  o.cell_radius = 1;
  EXPECT_THROW(KpnLoss{o}, std::invalid_argument);
  o.cell_radius = -1;
  o.sigmoid_centre = false;
  EXPECT_THROW(KpnLoss{o}, std::invalid_argument);
}

TEST(KpnLoss, BadInputIsRejected) {
  KpnLoss loss(options(2));
  nn::Tensor o0 = random_output(2, 1), o1 = random_output(4, 2), o2 = random_output(8, 3);
  auto instances = make_instances(1);
  EXPECT_THROW(loss.compute({&o0, &o1, &o2}, {instances[0]}, kInput), std::invalid_argument);
  instances[0][0].class_id = kClasses;
  EXPECT_THROW(loss.compute({&o0, &o1, &o2}, instances, kInput), std::invalid_argument);
  instances = make_instances(1);
  instances[0][0].keypoints.resize(2, kKeypoints + 1);
  instances[0][0].keypoints.setZero();
  EXPECT_THROW(loss.compute({&o0, &o1, &o2}, instances, kInput), std::invalid_argument);
  EXPECT_THROW(loss.set_stage(3), std::invalid_argument);
  EXPECT_THROW(loss.compute({&o0, &o1, &o2}, make_instances(1), 60), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
