// ConvAlgorithm: which kernel a Conv2d runs, switchable per layer and process-wide.
//
//   Reference  the plain loops of nn/reference/conv2d_ref.h (slow; for tests).
//   Im2col     im2col + single-threaded GEMMs (gemm.h) partitioned over OpenMP threads;
//              1x1 stride-1 unpadded convolutions are a plain GEMM without im2col.
//   Winograd   F(4x4, 3x3) for 3x3 stride-1 forward and backward-data, and its dual
//              F(3x3, 4x4) for their backward-weights; every other layer falls back to
//              Im2col.
//   Auto       Winograd where it measured faster (winograd_pays_off: in inference every
//              3x3 stride-1 layer with >= 16 channels whose transform is <= 32 MiB; in
//              training, which rebuilds the transform every call, and for backward-
//              weights: >= 16 channels and >= 32 output tiles of 4x4 in the batch), else
//              Im2col.
//
// The process-wide default is Auto unless the environment variable CULLNET_CONV_ALGO
// names another ("reference", "im2col", "winograd", "auto"; read once, on first use; any
// other value is an error). A layer's own setting, when not Default, wins.
#pragma once

#include <string>

namespace cullnet::nn {

enum class ConvAlgorithm { Default, Reference, Im2col, Winograd, Auto };

// "reference", "im2col", "winograd", "auto", "default".
std::string to_string(ConvAlgorithm a);
// Inverse of to_string; throws std::invalid_argument naming the string otherwise.
ConvAlgorithm parse_conv_algorithm(const std::string& name);

// The process-wide default (never Default). Thread-safe.
ConvAlgorithm default_conv_algorithm();
// Overrides the process-wide default (Default restores the environment's choice).
void set_default_conv_algorithm(ConvAlgorithm a);

}  // namespace cullnet::nn
