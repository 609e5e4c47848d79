// Drawing onto RGB images for people: projected 3D bounding boxes (estimate in one
// colour, ground truth in another), mask contours and short text (a confidence) in a
// built-in 5 x 7 bitmap font. Everything is clipped to the image; coordinates are
// pixel-centre coordinates (pose/camera.h). Images must have 3 channels.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "render/image.h"
#include "render/mask.h"

namespace cullnet::render {

struct Rgb {
  uint8_t r = 0, g = 0, b = 0;
};

// The segment a-b, clipped to the image (Liang-Barsky), rasterised with Bresenham's
// algorithm; thickness > 1 stamps a square brush of that side on each pixel. A segment
// with a non-finite end draws nothing.
void draw_line(Image& img, const Eigen::Vector2d& a, const Eigen::Vector2d& b, Rgb color,
               int thickness = 1);

// The 12 edges of a projected 3D box. points is (2, 9) in pose/keypoints.h order
// (column 0 the centre, columns 1..8 the corners j = 0..7) or (2, 8), corners only;
// corner j = (j&4 ? xmax : xmin, j&2 ? ymax : ymin, j&1 ? zmax : zmin), so corners j and k
// share an edge when j ^ k is 1, 2 or 4.
void draw_box(Image& img, const Eigen::Matrix2Xd& points, Rgb color, int thickness = 1);

// Colours the mask's boundary pixels: set pixels with a 4-neighbour that is not set.
void draw_mask_contour(Image& img, const Mask& mask, Rgb color);

// Text with its top-left corner at pixel (x, y); each glyph is 5 x 7 pixels on a 6 x 8
// cell, times `scale`. Characters: 0-9, A-Z (a-z are drawn as capitals), '.', ':', '-',
// '%' and space; any other throws std::invalid_argument naming it.
void draw_text(Image& img, int x, int y, const std::string& text, Rgb color, int scale = 1);
int text_width(const std::string& text, int scale = 1);  // pixels
int text_height(int scale = 1);                          // pixels

}  // namespace cullnet::render
