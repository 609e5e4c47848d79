// Convolution as im2col + GEMM (see im2col.h), partitioned over OpenMP threads by us;
// every GEMM is single-threaded (gemm.h). W (or W^T) is packed once per call for all
// bands, or once per weight update by the caller (inference). Small images: forward with
// the batch's output columns <= 2 Cout runs all images as one GEMM split over output
// channels; backward-data and backward-weights gather images with < 128 output columns
// into one GEMM (columns of all images side by side). One file per pass
// (conv_im2col_forward.cpp, _backward_data.cpp, _backward_weights.cpp), each entry point a
// dispatcher over that pass's named variants; the rules and their figures are in
// docs/kernels.md under "im2col ...".
//
//   forward:          y(n)(:, band) = W (Cout, K) * col(n, band) (K, Pb), then the epilogue
//                     (training, by channels, < 256 columns: y^T = col^T W^T, transposed back)
//   backward-data:    dcol = W^T (K, Cout) * dy(n)(:, band), then col2im into dx
//                     (fewer images than threads, bands < 256 columns: dcol^T = dy^T W)
//   backward-weights: dW (Cout, K) += dy(n)(:, band) * col(n, band)^T, db += row sums of dy
// Pointwise convolutions (1x1, stride 1, no padding) use x itself as the column matrix.
// Scratch comes from Workspace::for_this_thread(): no allocation once shapes are stable.
// Shapes: x (N, Cin, H, W); w (Cout, Cin, k, k) = (Cout, K); y, dy (N, Cout, Ho, Wo).
#pragma once

#include "nn/kernels/conv_epilogue.h"
#include "nn/kernels/conv_geometry.h"
#include "nn/kernels/gemm.h"

namespace cullnet::nn {

// y overwritten. `prepared`: W (Cout, K) already prepared for the GEMM (inference,
// conv2d.h), so the call skips packing it; null: packed here.
void im2col_conv_forward(const ConvGeometry& g, const float* x, const float* w,
                         const ConvEpilogue& epilogue, float* y,
                         const PreparedA* prepared = nullptr);
// dx overwritten.
void im2col_conv_backward_data(const ConvGeometry& g, const float* dy, const float* w, float* dx);
// dw accumulated into; db (may be null) accumulated into.
void im2col_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy, float* dw,
                                  float* db);

}  // namespace cullnet::nn
