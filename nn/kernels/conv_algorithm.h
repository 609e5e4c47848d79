// ConvAlgorithm: which kernel a Conv2d runs, switchable per layer and process-wide.
//
//   Reference  the plain loops of nn/reference/conv2d_ref.h (slow; for tests).
//   Im2col     im2col + single-threaded GEMMs (gemm.h) partitioned over OpenMP threads;
//              1x1 stride-1 unpadded convolutions are a plain GEMM without im2col.
//   Winograd   F(4x4, 3x3) for 3x3 stride-1 forward and backward-data (backward-data
//              needs padding <= 2), and its dual F(3x3, 4x4) for their backward-weights;
//              every other layer and pass falls back to Im2col.
//   Auto       Winograd where winograd_pays_off (winograd_policy.h) says it is faster,
//              else Im2col. The rule differs by whether the weight transform is kept
//              (inference forward) or rebuilt in every call (training forward and both
//              backward passes); both need Cin, Cout >= 16, and then
//                kept:     a transform (36 Cin Cout floats) of at most 96 MiB, at least 5
//                          tiles of 4x4 outputs in the batch, at least 60 % of the tiles'
//                          outputs inside the image, Cin Cout tiles >= 2^16;
//                per call: at least 32 tiles, 75 % of their outputs inside the image,
//                          Cin Cout tiles >= 3 2^16.
//
// The process-wide default is the switch CULLNET_CONV_ALGO (nn/switches.h: auto,
// reference, im2col or winograd; auto when unset). A layer's own setting, when not
// Default, wins.
#pragma once

#include <string>

namespace cullnet::nn {

enum class ConvAlgorithm { Default, Reference, Im2col, Winograd, Auto };

// "reference", "im2col", "winograd", "auto", "default".
std::string to_string(ConvAlgorithm a);
// Inverse of to_string; throws std::invalid_argument naming the string and the accepted
// names otherwise (nn/switches.h's format).
ConvAlgorithm parse_conv_algorithm(const std::string& name);

// The process-wide default (never Default). Thread-safe.
ConvAlgorithm default_conv_algorithm();
// Overrides the process-wide default (Default restores the environment's choice).
void set_default_conv_algorithm(ConvAlgorithm a);

}  // namespace cullnet::nn
