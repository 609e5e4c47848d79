// The training loss of the keypoint proposal network (CullNet paper, Sec. 3.1, eq. 4-7;
// the single-shot (YOLO-6D, Tekin et al. 2018) formulation it builds on).
//
// KPN output contract (nn/models/kpn.h, pose/proposals.h): per scale a raw tensor
// (N, 2n+1+c, G, G), G = S/32, S/16, S/8; channels 2k, 2k+1 are keypoint k's x, y
// offset in grid units from the cell's top-left corner, channel 2n the confidence, the
// last c channels the class scores. Keypoint 0 (the box centre) is squashed into its cell
// by a sigmoid, the others are free:
//   x_0 = sigmoid(o_0), y_0 = sigmoid(o_1);  x_k = o_2k, y_k = o_2k+1 (k >= 1);
//   pixel u = (j + x) * S / G, v = (i + y) * S / G   for the cell in row i, column j.
// Confidence: sigmoid(o_2n). Classes: softmax over the last c channels.
//
// Per scale, with R the responsible cells (the cell containing the projected centre of
// each object instance; when two instances fall into one cell the later one is kept)
// and B the other cells, over the whole batch:
//   L_pt    = 1/|R| sum_{r in R} sum_k |x_k(r) - x^_k(r)|^2            (eq. 5, grid units)
//   L_obj   = 1/|R| sum_{r in R} (sigmoid(o_conf(r)) - c^(r))^2           (eq. 6, object)
//   L_noobj = 1/|B| sum_{b in B} (sigmoid(o_conf(b)) - c^(b))^2          (eq. 6, no object)
//   L_id    = 1/|R| sum_{r in R} -log softmax(o_cls(r))[class(r)]        (eq. 7)
//   L       = sum over scales of lambda_pt L_pt + lambda_obj L_obj + lambda_noobj L_noobj
//             + lambda_id L_id                                            (eq. 4)
// c^(r) is the confidence function of eq. 1 (pose/confidence.h) of the predicted keypoints
// against the ground truth, in pixels of the network input, averaged over the keypoints.
// It is a target: no gradient flows through it (as in YOLO-6D).
// c^(b) of a no-object cell depends on KpnConfidenceTarget: kPaper (eq. 6 as written and
// as the authors' code does it) gives it eq. 1 of that cell's own predicted keypoints
// against the image's object (the best match when there are several), so a cell whose
// keypoints happen to land on the object is not pushed to 0; kZero (YOLO-6D's form) uses
// c^(b) = 0.
// Neighbour cells (cell_radius r > 0, not in the paper): every cell within Chebyshev
// distance r of an instance's responsible cell is an object cell too, in R with its own
// offsets and its own c^, so that the keypoints of the cells around the object are trained
// and a top-1 that lands one cell off still decodes good keypoints. Measured on the demo's
// KPN (paper form, 500 test images): its argmax was the responsible cell in 117 (median 2D
// 8.0 px), one cell off in 240 (19.2 px), farther in 143 (50.9 px); with r = 1 the median 2D
// of the argmax went from 19.6 to 13.1 px (docs/accuracy.md, "Neighbour cells"). Such a cell's
// centre lies outside it, so r > 0 needs the free centre offset (sigmoid_centre false):
//   x_0 = o_0, y_0 = o_1 like the corners. A cell near two instances takes the nearer one
// (its responsible cell first).
// Staged schedule (paper: 50 + 50 epochs): stage 1 uses only L_pt and L_id (the
// predictions are too poor for a meaningful confidence target), stage 2 all terms.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

#include "nn/tensor.h"

namespace cullnet::pipeline {

// One object instance of one training image, in the network's input pixels.
struct KpnInstance {
  Eigen::Matrix2Xd keypoints;  // (2, n), pixel (0, 0) = centre of the top-left pixel
  int class_id = 0;
};

// The confidence target of the no-object cells (eq. 6): see the header comment.
enum class KpnConfidenceTarget { kZero, kPaper };

struct KpnLossOptions {
  // Our defaults. The per-count normalisation of eq. 6 gives each of the |B| no-object
  // cells 1/|B| of lambda_noobj, against 1/|R| of lambda_obj for an object cell; with
  // |B|/|R| ~ G^2 (400 on a 20x20 grid) and lambda_noobj = 1, background cells that look
  // like the object were barely pushed down and won the top-1 (demo data, width 0.125,
  // 40 epochs: median 2D error 64 px). lambda_noobj = 30 makes the per-cell balance at the
  // finest grid about YOLO-6D's (object_scale 5 vs noobject_scale 0.1 on summed terms) and
  // halved that error (31 px, same run otherwise). The object confidence is weighted up
  // (YOLO-6D's object_scale 5) so that the responsible cells stand out of the background.
  int64_t keypoints = 9;  // n, as the network's KpnConfig
  double lambda_pt = 1.0;
  double lambda_obj = 5.0;
  double lambda_noobj = 30.0;
  double lambda_id = 1.0;
  // kZero with lambda_obj 5 / lambda_noobj 30 is our default; the paper's loss is kPaper
  // with lambda_obj = lambda_noobj = 1 (`train-kpn --conf-loss paper`).
  KpnConfidenceTarget noobj_target = KpnConfidenceTarget::kZero;
  // Object cells around each responsible cell (0: the paper's one cell), and the centre
  // offset's decoding; it must match the network's KpnConfig::sigmoid_centre.
  int64_t cell_radius = 0;
  bool sigmoid_centre = true;
  int stage = 2;       // 1: L_pt + L_id; 2: all terms
  double alpha = 2.0;  // eq. 1 sharpness
  double d_th = 30.0;  // eq. 1 distance threshold, pixels of the network input
};

// The options with cell_radius r and the free centre offset it needs.
inline KpnLossOptions with_neighbour_cells(int64_t r, KpnLossOptions o = {}) {
  o.cell_radius = r;
  o.sigmoid_centre = r == 0;
  return o;
}

struct KpnLossTerms {
  double total = 0;         // L (weighted, stage applied)
  double keypoints = 0;     // sum over scales of L_pt (unweighted)
  double obj = 0;           // sum over scales of L_obj
  double noobj = 0;         // sum over scales of L_noobj
  double id = 0;            // sum over scales of L_id
  int64_t responsible = 0;  // |R| summed over scales
};

// The targets of one scale, built from the ground truth and the current predictions.
struct KpnScaleTargets {
  int64_t grid = 0;  // G
  struct Cell {
    int64_t n = 0, i = 0, j = 0;  // image in batch, row, column
    Eigen::VectorXd offsets;      // (2n) target x^_0, y^_0, x^_1, ... in grid units
    double confidence = 0;        // c^ of eq. 1 (from the prediction, detached)
    int class_id = 0;
    double distance = 0;  // from the cell's centre to the instance's centre, grid units
  };
  std::vector<Cell> cells;  // object cells (responsible and neighbours), unique (n, i, j)
  // kPaper only: c^(b) of every cell (N, G, G), eq. 1 of the cell's predicted keypoints
  // against the image's objects (the best match), from the output the targets were built
  // from (detached); empty under kZero (c^(b) = 0).
  std::vector<float> noobj_confidence;
};

class KpnLoss {
 public:
  explicit KpnLoss(const KpnLossOptions& options = {});

  // outputs: the three KPN outputs (N, 2n+1+c, G_s, G_s); instances[n]: the objects of
  // image n; input_size S (pixels). Builds the targets, computes L and fills gradients()
  // with dL/d(outputs). Throws ShapeError / std::invalid_argument on inconsistent input.
  KpnLossTerms compute(const std::array<const nn::Tensor*, 3>& outputs,
                       const std::vector<std::vector<KpnInstance>>& instances, int64_t input_size);

  // dL/d(output s), shapes as the outputs; valid after compute().
  const std::array<nn::Tensor, 3>& gradients() const { return grads_; }
  const std::array<KpnScaleTargets, 3>& targets() const { return targets_; }
  const KpnLossOptions& options() const { return options_; }
  void set_stage(int stage);

  // The two halves of compute(), public for the gradient check.
  // Targets of one scale from ground truth and the current output (N, C, G, G).
  KpnScaleTargets build_targets(const nn::Tensor& output,
                                const std::vector<std::vector<KpnInstance>>& instances,
                                int64_t input_size) const;

 private:
  // (2, K) keypoints, pixels of the input, that cell (i, j) of image n predicts.
  Eigen::Matrix2Xd decode(const nn::Tensor& output, int64_t n, int64_t i, int64_t j, double cell,
                          int64_t K) const;

  KpnLossOptions options_;
  std::array<KpnScaleTargets, 3> targets_;
  std::array<nn::Tensor, 3> grads_;
};

// The loss of one scale for fixed targets, in T = float (training) or double (gradient
// check). out: (N, C, G, G) contiguous; grad (same size) receives dL/d(out) when not
// null (overwritten). Adds the unweighted terms to *terms and returns the weighted sum.
template <class T>
double kpn_scale_loss(const T* out, int64_t N, int64_t C, int64_t G, int64_t keypoints,
                      const KpnScaleTargets& targets, const KpnLossOptions& options, T* grad,
                      KpnLossTerms* terms);

}  // namespace cullnet::pipeline
