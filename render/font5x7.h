// The overlay's bitmap font: 5 x 7 glyphs, one byte per row, bit 4 the leftmost pixel.
#pragma once

#include <array>
#include <cstdint>

namespace cullnet::render::font {

constexpr int kGlyphWidth = 5, kGlyphHeight = 7;
constexpr int kCellWidth = 6, kCellHeight = 8;  // glyph plus one pixel of spacing

using Glyph = std::array<uint8_t, kGlyphHeight>;

// The glyph of c (lowercase letters map to capitals); nullptr when the font lacks it.
const Glyph* glyph(char c);

}  // namespace cullnet::render::font
