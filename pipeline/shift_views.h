// Shift views (not in the paper): the KPN's last pass is read again on copies of its window
// shifted by half a cell of the finest grid, and each proposal's keypoints are averaged with
// its counterparts in those views before EPnP.
//
// Why: a cell predicts keypoints as offsets from its own corner (eq. 1's cells, stride 8 at
// the finest scale), and its error depends on where the object falls on the grid. Shifting
// the window by half a cell moves the object to another grid phase, so the views' errors
// are partly independent and their mean is closer to the truth than any one of them. The
// top-k cells of one forward share that phase, which is why pooling them gains less
// (docs/accuracy.md, "What holds CullNet back"). Measured in docs/accuracy.md, "Shift
// views".
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "pipeline/kpn_proposer.h"
#include "pipeline/pose_hypothesis.h"
#include "pose/camera.h"

namespace cullnet::pipeline {

// Views in all, the unshifted one included: 1 is off; at most 9 (the unshifted view and the
// 8 half-cell neighbours).
inline constexpr int kMaxShiftViews = 9;

// The finest grid's cell in network input pixels (stride 8: the S/8 grid).
inline constexpr double kFinestCellPx = 8;

// Each shifted view offers its this many most confident proposals as counterparts, whatever
// the estimator's k: a view's low-ranked cells (at the object's edge) have poorer keypoints,
// and the nearest of many candidates would follow a proposal's own error. Chosen on the
// benchmark's validation images, where 3 led CullNet's top-6 pick on both networks
// measured (docs/accuracy.md, "Shift views"); it also keeps eval's k = 1, 6, 16 subsets
// those of an estimator run with that k.
inline constexpr int kShiftViewCandidates = 3;

// View v (1 .. 8) of `window` for a KPN with input side `input_size`: the same size, moved
// by half a finest cell of that window (kFinestCellPx / 2 input pixels, in image pixels
// window.width / input_size each) in x and y by (1, 0), (0, 1), (1, 1), (-1, 0), (0, -1),
// (-1, -1), (1, -1), (-1, 1) halves, in that order: the first three with the unshifted
// view are the four phases of the grid. Throws std::invalid_argument for another v or
// input_size < 1.
ImageWindow shifted_window(const ImageWindow& window, int64_t input_size, int v);

// Each valid hypothesis of `hyps` takes the mean of its own keypoints and those of its
// nearest valid hypothesis in each of `views` (nearest by the mean distance over the
// keypoints, used when that distance is below `radius_px` image pixels), and its pose is
// EPnP's on the mean (the hypothesis keeps its keypoints and pose where EPnP fails).
// Hypotheses keep their order, confidence and cell. Returns how many hypotheses were
// averaged with at least one view.
int average_shift_views(std::vector<PoseHypothesis>& hyps,
                        const std::vector<std::vector<PoseHypothesis>>& views, double radius_px,
                        const pose::Intrinsics& K, const Eigen::Matrix3Xd& model_keypoints,
                        bool refine);

}  // namespace cullnet::pipeline
