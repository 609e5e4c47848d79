#include "pipeline/multi_object_estimator.h"

#include <algorithm>
#include <chrono>
#include <stdexcept>

namespace cullnet::pipeline {

MultiObjectEstimator::MultiObjectEstimator(const std::string& kpn_weights,
                                           const std::vector<ObjectModel>& objects,
                                           const MultiObjectOptions& o)
    : kpn_(std::make_shared<KpnProposer>(kpn_weights)) {
  if (objects.empty()) throw std::invalid_argument("MultiObjectEstimator: no objects given");
  for (size_t i = 0; i < objects.size(); ++i) {
    const ObjectModel& m = objects[i];
    // Without an id, the object of class i (the KPN file's id for it, else i + 1).
    int obj_id = m.obj_id, class_id = m.class_id;
    if (obj_id <= 0) {
      class_id = class_id >= 0 ? class_id : static_cast<int>(i);
      obj_id = class_id < static_cast<int>(kpn_->object_ids().size())
                   ? kpn_->object_ids()[static_cast<size_t>(class_id)]
                   : class_id + 1;
    }
    if (std::find(obj_ids_.begin(), obj_ids_.end(), obj_id) != obj_ids_.end())
      throw std::invalid_argument("MultiObjectEstimator: object " + std::to_string(obj_id) +
                                  " given twice");
    PoseEstimatorOptions eo;
    eo.k = o.k;
    eo.use_cullnet = o.use_cullnet;
    eo.refine = o.refine;
    eo.min_confidence = o.min_confidence;
    eo.detect_by = o.detect_by;
    eo.zoom = o.zoom;
    eo.mesh_scale = m.mesh_scale;
    eo.bias_file = m.bias_file;
    eo.class_id = class_id >= 0 ? class_id : kpn_->class_of(obj_id, static_cast<int>(i));
    objects_.emplace_back(kpn_, m.cullnet_weights, m.mesh_path, eo);
    obj_ids_.push_back(obj_id);
  }
}

MultiObjectEstimator::~MultiObjectEstimator() = default;
MultiObjectEstimator::MultiObjectEstimator(MultiObjectEstimator&&) noexcept = default;
MultiObjectEstimator& MultiObjectEstimator::operator=(MultiObjectEstimator&&) noexcept = default;

std::vector<ObjectEstimate> MultiObjectEstimator::estimate(const render::Image& image,
                                                           const pose::Intrinsics& K) {
  const auto t0 = std::chrono::steady_clock::now();
  EstimateTimings shared;
  kpn_->run(image, &shared);
  const double kpn_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  std::vector<ObjectEstimate> out;
  for (size_t i = 0; i < objects_.size(); ++i) {
    ObjectEstimate oe;
    oe.obj_id = obj_ids_[i];
    oe.estimate = objects_[i].estimate_from_kpn(image, K);
    if (i == 0) {
      oe.estimate.timings.resize = shared.resize, oe.estimate.timings.kpn = shared.kpn;
      oe.estimate.timings.total += kpn_ms;
    }
    out.push_back(std::move(oe));
  }
  return out;
}

size_t MultiObjectEstimator::size() const {
  return objects_.size();
}
PoseEstimator& MultiObjectEstimator::object(size_t i) {
  return objects_.at(i);
}
int MultiObjectEstimator::obj_id(size_t i) const {
  return obj_ids_.at(i);
}

}  // namespace cullnet::pipeline
