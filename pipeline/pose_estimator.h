// PoseEstimator: the embedding API of cullnet -- one RGB image and its camera in, ranked
// 6-DoF pose hypotheses of the known object out (CullNet paper, Sec. 3):
//   1. the KPN proposes n = 9 keypoints per cell at three scales (image resized to the
//      network input; keypoints mapped back to image pixels),
//   2. the top-k proposals by KPN confidence each give a pose by EPnP (with the zoom pass,
//      options.zoom, steps 1-2 again on a window around the first pass's best proposal),
//   3. for each pose, the mesh's mask is rasterised and a (k, 4, 112, 112) RGB + mask
//      patch batch is cut from the image,
//   4. CullNet scores every patch with its estimate of the calibrated confidence (eq. 2-3);
//      hypotheses are ranked by it (or, without CullNet, by the KPN confidence),
//   5. optionally the per-object bias correction of the z translation (Sec. 3.4) is added,
//   6. the detection score (the KPN's top confidence, or CullNet's of the chosen pose) below
//      min_confidence reports the object as not found.
// Several objects of one multi-class KPN share its forward: pipeline/multi_object_estimator.h.
//
// Thread safety: an instance keeps its networks' buffers, so one instance serves one
// thread at a time; separate instances share nothing (no globals) and may run
// concurrently from different threads.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "nn/tensor.h"
#include "pipeline/kpn_proposer.h"
#include "pipeline/pose_hypothesis.h"
#include "pipeline/zoom_window.h"
#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/image.h"

namespace cullnet::render {
struct CropJitter;
}

namespace cullnet::pipeline {

struct PoseEstimatorOptions {
  int k = 6;                // proposals turned into poses (paper: 6 at test time)
  bool use_cullnet = true;  // false: rank by the KPN confidence (the argmax baseline)
  std::string bias_file;    // z offsets written by `cullnet bias`; empty: none
  double mesh_scale = 1.0;  // factor to metres for load_mesh (BOP .ply: 0.001)
  int class_id = 0;         // the KPN class of this object (a one-class KPN: always 0)
  // > 0: the object's BOP id; the class is then the one the KPN file records for it
  // (KpnProposer::class_of, with class_id as the fallback for files without ids).
  int obj_id = 0;
  bool refine = false;  // Levenberg-Marquardt refinement after EPnP
  // The zoom pass (pipeline/zoom_window.h; not in the paper): steps 1-2 run again on a
  // window around the first pass's most confident proposal, and its top k replace the
  // first pass's. The default, kZoomAuto, takes the share the KPN file records (off for a
  // file without one); options() then holds the resolved share. Measured:
  // docs/accuracy.md, "Zoom pass".
  ZoomOptions zoom;
  int patch_size = 112;  // without CullNet (train-cull); else CullNet's input size
  // The crop around each pose's mask grows by this fraction of the box on each side
  // (render::PatchOptions::padding). Without CullNet (train-cull) this value; with it the
  // one its file records (metadata `patch_padding`, absent: 0, the paper's tight crop).
  double patch_padding = 0.0;
  // "Not found" when the detection score (detect_by) is below min_confidence; 0: always
  // found when a pose exists. The defaults are measured (docs/accuracy.md, "Not found").
  DetectionScore detect_by = kDefaultDetectionScore;
  double min_confidence = kDefaultMinConfidence;
};

class PoseEstimator {
 public:
  // kpn_weights / cullnet_weights: files written by train-kpn / train-cull (cullnet_weights
  // may be empty when options.use_cullnet is false). Throws (naming the file) when a file
  // is missing or holds another network.
  PoseEstimator(const std::string& kpn_weights, const std::string& cullnet_weights,
                const std::string& mesh_path, const PoseEstimatorOptions& options = {});
  // The same on a KPN that other estimators share (one forward for several objects):
  // estimate() runs it, estimate_from_kpn() uses its last run.
  PoseEstimator(std::shared_ptr<KpnProposer> kpn, const std::string& cullnet_weights,
                const std::string& mesh_path, const PoseEstimatorOptions& options = {});
  ~PoseEstimator();
  PoseEstimator(PoseEstimator&&) noexcept;
  PoseEstimator& operator=(PoseEstimator&&) noexcept;

  // image: RGB (H, W, 3). Throws std::invalid_argument for an empty or non-RGB image or
  // non-finite / non-positive intrinsics.
  PoseEstimate estimate(const render::Image& image, const pose::Intrinsics& K);
  // estimate() without the KPN forward: steps 2-6 on the shared KPN's last run(), which
  // must have been on `image`.
  PoseEstimate estimate_from_kpn(const render::Image& image, const pose::Intrinsics& K);

  // The two halves of estimate(), for training CullNet and for evaluation:
  // steps 1-2 for the top `k` proposals (ranked by KPN confidence), no bias correction;
  std::vector<PoseHypothesis> propose(const render::Image& image, const pose::Intrinsics& K, int k,
                                      EstimateTimings* timings = nullptr);
  // propose() without the KPN forward: step 2 (and the zoom pass) on the shared KPN's last
  // run(), which must have been on `image`.
  std::vector<PoseHypothesis> propose_from_kpn(const render::Image& image,
                                               const pose::Intrinsics& K, int k,
                                               EstimateTimings* timings = nullptr);
  // step 3 alone: the (k, 4, S_c, S_c) patches of the hypotheses (sets mask_empty; an
  // invalid or empty-mask hypothesis gets an all-zero patch). Owned by the estimator,
  // overwritten by the next call. Used by train-cull, whose CullNet is in training;
  // `crop_jitter` (null: none; else one per hypothesis) changes each crop window for
  // training-time augmentation (render/patch.h).
  const nn::Tensor& make_patches(const render::Image& image, const pose::Intrinsics& K,
                                 std::vector<PoseHypothesis>& hypotheses,
                                 EstimateTimings* timings = nullptr,
                                 const std::vector<render::CropJitter>* crop_jitter = nullptr);
  // steps 3-4 on any poses: fills cullnet_confidence and mask_empty (needs CullNet).
  void score(const render::Image& image, const pose::Intrinsics& K,
             std::vector<PoseHypothesis>& hypotheses, EstimateTimings* timings = nullptr);

  const PoseEstimatorOptions& options() const;
  double bias_offset() const;                       // metres added to t.z (0 without a bias file)
  double object_diameter() const;                   // metres, of the mesh
  const Eigen::Matrix3Xd& model_keypoints() const;  // (3, 9)
  int64_t kpn_input_size() const;                   // S: the KPN's grids are S/32, S/16, S/8
  const pose::Mesh& mesh() const;                   // metres
  KpnProposer& kpn();                               // the (possibly shared) KPN

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// "fx,fy,cx,cy" -> Intrinsics; throws std::invalid_argument quoting the string unless it
// is four finite numbers with fx, fy > 0.
pose::Intrinsics parse_intrinsics(const std::string& text);

}  // namespace cullnet::pipeline
