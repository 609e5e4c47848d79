#include "nn/tensor.h"

#include <sys/mman.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <new>
#include <sstream>

namespace cullnet::nn {

namespace {

constexpr size_t kAlign = 64;
constexpr size_t kHugePage = size_t{2} << 20;

// Large buffers are aligned to a huge page and advised to use transparent huge pages
// where the kernel offers them: first-touch page faults are what this machine pays
// most for on fresh memory.
float* allocate_floats(int64_t count) {
  const size_t bytes = static_cast<size_t>(count) * sizeof(float);
  const size_t align = bytes >= kHugePage ? kHugePage : kAlign;
  const size_t rounded = (bytes + align - 1) / align * align;
  void* p = std::aligned_alloc(align, rounded);
  if (!p) throw std::bad_alloc();
  if (align == kHugePage) madvise(p, rounded, MADV_HUGEPAGE);
  return static_cast<float*>(p);
}

}  // namespace

Shape::Shape(std::initializer_list<int64_t> dims) {
  if (dims.size() < 1 || dims.size() > kMaxRank)
    throw ShapeError("Shape: rank must be 1.." + std::to_string(kMaxRank) + ", got " +
                     std::to_string(dims.size()));
  for (int64_t d : dims) {
    if (d < 0) throw ShapeError("Shape: negative dimension " + std::to_string(d));
    dims_[rank_++] = d;
  }
}

int64_t Shape::operator[](int i) const {
  if (i < 0 || i >= rank_)
    throw ShapeError("Shape " + str() + ": no dimension " + std::to_string(i));
  return dims_[i];
}

int64_t Shape::numel() const {
  if (rank_ == 0) return 0;
  int64_t n = 1;
  for (int i = 0; i < rank_; ++i) n *= dims_[i];
  return n;
}

std::string Shape::str() const {
  std::ostringstream s;
  s << '(';
  for (int i = 0; i < rank_; ++i) s << (i ? ", " : "") << dims_[i];
  s << ')';
  return s.str();
}

bool Shape::operator==(const Shape& o) const {
  if (rank_ != o.rank_) return false;
  for (int i = 0; i < rank_; ++i)
    if (dims_[i] != o.dims_[i]) return false;
  return true;
}

Tensor::Tensor(const Shape& shape) {
  resize(shape);
  zero();
}

Tensor::Tensor(const Tensor& o) {
  resize(o.shape_);
  if (numel_) std::memcpy(data_, o.data_, numel_ * sizeof(float));
}

Tensor& Tensor::operator=(const Tensor& o) {
  if (this != &o) {
    resize(o.shape_);
    if (numel_) std::memcpy(data_, o.data_, numel_ * sizeof(float));
  }
  return *this;
}

Tensor::Tensor(Tensor&& o) noexcept
    : shape_(o.shape_), numel_(o.numel_), capacity_(o.capacity_), data_(o.data_) {
  o.shape_ = Shape();
  o.numel_ = o.capacity_ = 0;
  o.data_ = nullptr;
}

Tensor& Tensor::operator=(Tensor&& o) noexcept {
  if (this != &o) {
    std::free(data_);
    shape_ = o.shape_;
    numel_ = o.numel_;
    capacity_ = o.capacity_;
    data_ = o.data_;
    o.shape_ = Shape();
    o.numel_ = o.capacity_ = 0;
    o.data_ = nullptr;
  }
  return *this;
}

Tensor::~Tensor() {
  std::free(data_);
}

void Tensor::resize(const Shape& shape) {
  const int64_t n = shape.numel();
  if (n > capacity_) {
    float* fresh = allocate_floats(n);
    if (numel_) std::memcpy(fresh, data_, numel_ * sizeof(float));
    std::free(data_);
    data_ = fresh;
    capacity_ = n;
  }
  shape_ = shape;
  numel_ = n;
}

void Tensor::zero() {
  if (numel_) std::memset(data_, 0, numel_ * sizeof(float));
}

void Tensor::fill(float v) {
  std::fill(data_, data_ + numel_, v);
}

int64_t Tensor::dim4(int i) const {
  if (shape_.rank() != 4)
    throw ShapeError("expected a rank-4 (N, C, H, W) tensor, got " + shape_.str());
  return shape_[i];
}

float& Tensor::at(int64_t n, int64_t c, int64_t h, int64_t w) {
  return data_[((n * dim4(1) + c) * dim4(2) + h) * dim4(3) + w];
}

float Tensor::at(int64_t n, int64_t c, int64_t h, int64_t w) const {
  return data_[((n * dim4(1) + c) * dim4(2) + h) * dim4(3) + w];
}

void require_shape(const Tensor& t, const Shape& expected, const std::string& what) {
  if (t.shape() != expected)
    throw ShapeError(what + ": expected " + expected.str() + ", got " + t.shape().str());
}

void require_same_shape(const Tensor& a, const Tensor& b, const std::string& what) {
  if (a.shape() != b.shape())
    throw ShapeError(what + ": shapes differ, " + a.shape().str() + " vs " + b.shape().str());
}

void require_rank(const Tensor& t, int rank, const std::string& what) {
  if (t.rank() != rank)
    throw ShapeError(what + ": expected rank " + std::to_string(rank) + ", got " + t.shape().str());
}

}  // namespace cullnet::nn
