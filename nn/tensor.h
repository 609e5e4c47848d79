// Tensor: the one data type of the nn library.
//
// Layout convention, used everywhere in this project: tensors are float32, contiguous,
// row-major with the LAST dimension fastest. Rank-4 activations are NCHW (W fastest),
// so element (n, c, h, w) lives at ((n*C + c)*H + h)*W + w. Shapes are always written
// outermost first: (N, C, H, W) for activations, (Cout, Cin, kH, kW) for conv kernels,
// (F_out, F_in) for linear weights, (C) for per-channel vectors.
//
// A Tensor owns a 64-byte aligned buffer (2 MiB aligned + MADV_HUGEPAGE when large).
// resize() keeps the buffer when it is big enough, so layers that resize their output
// on every call touch fresh pages only once. Eigen is used inside kernels as a Map over
// data(); it is never the storage type.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <stdexcept>
#include <string>

namespace cullnet::nn {

// Thrown for every shape mismatch; the message names the operation and both shapes.
class ShapeError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Shape {
  static constexpr int kMaxRank = 4;

  Shape() = default;
  Shape(std::initializer_list<int64_t> dims);

  int rank() const { return rank_; }
  int64_t operator[](int i) const;  // checked
  int64_t numel() const;
  std::string str() const;  // "(2, 3, 416, 416)"

  bool operator==(const Shape& o) const;
  bool operator!=(const Shape& o) const { return !(*this == o); }

 private:
  int rank_ = 0;
  std::array<int64_t, kMaxRank> dims_{};
};

class Tensor {
 public:
  Tensor() = default;
  explicit Tensor(const Shape& shape);  // zero-filled
  Tensor(std::initializer_list<int64_t> dims) : Tensor(Shape(dims)) {}

  Tensor(const Tensor& o);
  Tensor& operator=(const Tensor& o);
  Tensor(Tensor&& o) noexcept;
  Tensor& operator=(Tensor&& o) noexcept;
  ~Tensor();

  // Sets the shape. Keeps the buffer (and its contents, uninitialised beyond the old
  // size) when its capacity suffices; otherwise allocates a larger one.
  void resize(const Shape& shape);
  void zero();
  void fill(float v);

  const Shape& shape() const { return shape_; }
  int rank() const { return shape_.rank(); }
  int64_t dim(int i) const { return shape_[i]; }
  int64_t numel() const { return numel_; }
  bool empty() const { return numel_ == 0; }

  // Rank-4 accessors (N, C, H, W); they throw ShapeError on other ranks.
  int64_t n() const { return dim4(0); }
  int64_t c() const { return dim4(1); }
  int64_t h() const { return dim4(2); }
  int64_t w() const { return dim4(3); }

  float* data() { return data_; }
  const float* data() const { return data_; }
  float& operator[](int64_t i) { return data_[i]; }
  float operator[](int64_t i) const { return data_[i]; }
  float& at(int64_t n, int64_t c, int64_t h, int64_t w);
  float at(int64_t n, int64_t c, int64_t h, int64_t w) const;

 private:
  int64_t dim4(int i) const;

  Shape shape_;
  int64_t numel_ = 0;
  int64_t capacity_ = 0;  // floats
  float* data_ = nullptr;
};

// Throws ShapeError "<what>: expected (..), got (..)" unless the shapes are equal.
void require_shape(const Tensor& t, const Shape& expected, const std::string& what);
void require_same_shape(const Tensor& a, const Tensor& b, const std::string& what);
void require_rank(const Tensor& t, int rank, const std::string& what);

}  // namespace cullnet::nn
