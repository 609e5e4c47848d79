#include "nn/models/kpn.h"

#include <cmath>
#include <random>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/models/network_file.h"

namespace cullnet::nn::models {

int64_t KpnConfig::channels(int64_t cfg_channels) const {
  return std::max<int64_t>(1, std::llround(static_cast<double>(cfg_channels) * width));
}

void KpnConfig::validate() const {
  if (input_size <= 0 || input_size % 32 != 0)
    throw std::invalid_argument("KPN input_size must be a positive multiple of 32, got " +
                                std::to_string(input_size));
  if (keypoints < 1)
    throw std::invalid_argument("KPN keypoints must be >= 1, got " + std::to_string(keypoints));
  if (classes < 0)
    throw std::invalid_argument("KPN classes must be >= 0, got " + std::to_string(classes));
  if (!(width > 0) || !std::isfinite(width))
    throw std::invalid_argument("KPN width must be a positive number, got " +
                                std::to_string(width));
}

namespace {

// out = a + b (same shape), into a reused buffer.
void add_into(const Tensor& a, const Tensor& b, Tensor& out) {
  require_same_shape(a, b, "KeypointProposalNet gradient sum");
  out.resize(a.shape());
  const float* pa = a.data();
  const float* pb = b.data();
  float* po = out.data();
  detail::parallel_ranges(a.numel(), [&](int64_t begin, int64_t end) {
#pragma omp simd
    for (int64_t i = begin; i < end; ++i) po[i] = pa[i] + pb[i];
  });
}

}  // namespace

KeypointProposalNet::KeypointProposalNet(const KpnConfig& config) : config_(config) {
  config_.validate();
  const KpnConfig& c = config_;
  convs_.resize(kCfgLayers);
  auto make = [&](int i, int64_t in, int64_t cfg_out, int64_t k, int64_t s) {
    convs_[i] = std::make_unique<DarknetConv>(in, c.channels(cfg_out), k, s, true);
    return c.channels(cfg_out);
  };

  // Backbone (Darknet-53), layers 0..74.
  int64_t ch = make(0, 3, 32, 3, 1);
  const std::array<int, 5> downs = {1, 5, 12, 37, 62};
  const std::array<int, 5> blocks = {1, 2, 8, 8, 4};
  const std::array<int64_t, 5> widths = {64, 128, 256, 512, 1024};
  for (int s = 0; s < 5; ++s) {
    Stage& st = stages_[s];
    st.down = downs[s];
    ch = make(st.down, ch, widths[s], 3, 2);
    st.blocks.resize(blocks[s]);
    for (int b = 0; b < blocks[s]; ++b) {
      Residual& r = st.blocks[b];
      r.a = st.down + 1 + 3 * b;
      r.b = r.a + 1;
      const int64_t mid = make(r.a, ch, widths[s] / 2, 1, 1);
      make(r.b, mid, widths[s], 3, 1);
    }
  }
  const int64_t ch36 = c.channels(256), ch61 = c.channels(512), ch74 = c.channels(1024);

  // Five alternating 1x1 / 3x3 convs, a 3x3 conv, and the linear output conv.
  auto head = [&](int first, int64_t in, int64_t cfg_c) {
    int64_t x = in;
    for (int j = 0; j < 6; ++j)
      x = make(first + j, x, j % 2 == 0 ? cfg_c : 2 * cfg_c, j % 2 == 0 ? 1 : 3, 1);
    convs_[first + 6] =
        std::make_unique<DarknetConv>(x, c.output_channels(), 1, 1, /*batch_normalize=*/false);
  };
  head(75, ch74, 512);                                        // 75..81
  const int64_t ch84 = make(84, c.channels(512), 256, 1, 1);  // input: layer 79
  head(87, ch84 + ch61, 256);                                 // 87..93, input route(85, 61)
  const int64_t ch96 = make(96, c.channels(256), 128, 1, 1);  // input: layer 91
  head(99, ch96 + ch36, 128);                                 // 99..105, input route(97, 36)
  init(0);
}

void KeypointProposalNet::init(uint64_t seed) {
  std::mt19937_64 rng(seed);
  for (auto& [i, cv] : convs()) cv->init(rng);
}

std::vector<std::pair<int, DarknetConv*>> KeypointProposalNet::convs() {
  std::vector<std::pair<int, DarknetConv*>> out;
  for (int i = 0; i < kCfgLayers; ++i)
    if (convs_[i]) out.emplace_back(i, convs_[i].get());
  return out;
}

std::vector<NamedTensor> KeypointProposalNet::collect() {
  std::vector<NamedTensor> out;
  for (auto& [i, cv] : convs()) cv->collect("layers." + std::to_string(i) + ".", out);
  return out;
}

void KeypointProposalNet::set_training(bool training) {
  training_ = training;
  for (auto& [i, cv] : convs()) cv->set_training(training);
  up85_.set_training(training);
  up97_.set_training(training);
}

void KeypointProposalNet::set_use_reference(bool on) {
  for (auto& [i, cv] : convs()) cv->set_use_reference(on);
  for (Stage& s : stages_)
    for (Residual& r : s.blocks) r.add.set_use_reference(on);
  up85_.set_use_reference(on);
  up97_.set_use_reference(on);
  route86_.set_use_reference(on);
  route98_.set_use_reference(on);
}

const Tensor& KeypointProposalNet::chain_forward(int first, int last, const Tensor& x) {
  const Tensor* h = &x;
  for (int i = first; i <= last; ++i) h = &conv(i).forward(*h);
  return *h;
}

const Tensor& KeypointProposalNet::chain_backward(int first, int last, const Tensor& dy) {
  const Tensor* d = &dy;
  for (int i = last; i >= first; --i) d = &conv(i).backward(*d);
  return *d;
}

// Residual block (cfg [shortcut] from=-3): y = x + conv_b(conv_a(x)).
const Tensor& KeypointProposalNet::stage_forward(Stage& s, const Tensor& x) {
  const Tensor* h = &conv(s.down).forward(x);
  for (Residual& r : s.blocks) {
    const Tensor& f = conv(r.b).forward(conv(r.a).forward(*h));
    h = &r.add.forward(*h, f);
  }
  return *h;
}

// dL/dx = dy + conv_a'(conv_b'(dy)) for each block, last block first.
const Tensor& KeypointProposalNet::stage_backward(Stage& s, const Tensor& dy) {
  const Tensor* d = &dy;
  for (auto it = s.blocks.rbegin(); it != s.blocks.rend(); ++it) {
    const Tensor& g = it->add.backward(*d);
    const Tensor& da = conv(it->a).backward(conv(it->b).backward(g));
    add_into(da, g, it->dx);
    d = &it->dx;
  }
  return conv(s.down).backward(*d);
}

std::array<const Tensor*, 3> KeypointProposalNet::forward(const Tensor& x) {
  if (x.rank() != 4 || x.c() != 3 || x.h() % 32 != 0 || x.w() % 32 != 0 || x.h() == 0 || x.w() == 0)
    throw ShapeError(
        "KeypointProposalNet: input (N, 3, H, W) with H, W multiples of 32 "
        "expected, got " +
        x.shape().str());
  input_shape_ = x.shape();
  const Tensor& h0 = conv(0).forward(x);
  const Tensor& h4 = stage_forward(stages_[0], h0);
  const Tensor& h11 = stage_forward(stages_[1], h4);
  const Tensor& h36 = stage_forward(stages_[2], h11);
  const Tensor& h61 = stage_forward(stages_[3], h36);
  const Tensor& h74 = stage_forward(stages_[4], h61);

  const Tensor& h79 = chain_forward(75, 79, h74);
  const Tensor& out0 = chain_forward(80, 81, h79);
  const Tensor& h86 = route86_.forward(up85_.forward(conv(84).forward(h79)), h61);
  const Tensor& h91 = chain_forward(87, 91, h86);
  const Tensor& out1 = chain_forward(92, 93, h91);
  const Tensor& h98 = route98_.forward(up97_.forward(conv(96).forward(h91)), h36);
  const Tensor& out2 = chain_forward(99, 105, h98);
  return {&out0, &out1, &out2};
}

const Tensor& KeypointProposalNet::backward(const Tensor& d_out0, const Tensor& d_out1,
                                            const Tensor& d_out2) {
  if (!training_) throw std::logic_error("KeypointProposalNet::backward in inference mode");
  // S/8 branch: 105..99, route 98 = (97, 36), upsample 97, conv 96 (input 91).
  route98_.backward(chain_backward(99, 105, d_out2), d97_, d36_route_);
  const Tensor& d91_from_96 = conv(96).backward(up97_.backward(d97_));
  add_into(chain_backward(92, 93, d_out1), d91_from_96, d91_);
  // S/16 branch: 91..87, route 86 = (85, 61), upsample 85, conv 84 (input 79).
  route86_.backward(chain_backward(87, 91, d91_), d85_, d61_route_);
  const Tensor& d79_from_84 = conv(84).backward(up85_.backward(d85_));
  add_into(chain_backward(80, 81, d_out0), d79_from_84, d79_);
  // S/32 head and the backbone; layers 61 and 36 also fed the routes.
  const Tensor& d74 = chain_backward(75, 79, d79_);
  add_into(stage_backward(stages_[4], d74), d61_route_, d61_);
  add_into(stage_backward(stages_[3], d61_), d36_route_, d36_);
  const Tensor& d11 = stage_backward(stages_[2], d36_);
  const Tensor& d4 = stage_backward(stages_[1], d11);
  const Tensor& d0 = stage_backward(stages_[0], d4);
  return conv(0).backward(d0);
}

void KeypointProposalNet::set_input_gradient(bool on) {
  conv(0).conv().set_input_gradient(on);
}

double KeypointProposalNet::flops(int64_t batch) const {
  // The forward graph again, on shapes only.
  const int64_t s = config_.input_size;
  double total = 0;
  Shape in{batch, 3, s, s};
  auto run = [&](int i, const Shape& x) {
    const Conv2d& cv = convs_[i]->conv();
    total += cv.flops(x);
    return cv.output_shape(x);
  };
  Shape h = run(0, in);
  Shape h36, h61;
  for (int st = 0; st < 5; ++st) {
    h = run(stages_[st].down, h);
    for (const Residual& r : stages_[st].blocks) run(r.b, run(r.a, h));
    if (st == 2) h36 = h;
    if (st == 3) h61 = h;
  }
  auto chain = [&](int first, int last, Shape x) {
    for (int i = first; i <= last; ++i) x = run(i, x);
    return x;
  };
  auto route = [](const Shape& up, const Shape& skip) {
    return Shape{up[0], up[1] + skip[1], skip[2], skip[3]};
  };
  auto upsample = [](const Shape& x) { return Shape{x[0], x[1], 2 * x[2], 2 * x[3]}; };
  const Shape h79 = chain(75, 79, h);
  chain(80, 81, h79);
  const Shape h91 = chain(87, 91, route(upsample(run(84, h79)), h61));
  chain(92, 93, h91);
  chain(99, 105, route(upsample(run(96, h91)), h36));
  return total;
}

int64_t KeypointProposalNet::parameter_count() {
  int64_t n = 0;
  for (const NamedTensor& t : collect())
    if (t.param) n += t.value->numel();
  return n;
}

std::map<std::string, std::string> KeypointProposalNet::metadata() const {
  return kpn_metadata(config_);
}

}  // namespace cullnet::nn::models
