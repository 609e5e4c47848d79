#include "render/clip.h"

namespace cullnet::render {

ClipPlanes::ClipPlanes(const pose::Intrinsics& K, double z_near, double umin, double umax,
                       double vmin, double vmax) {
  plane[0] << 0, 0, 1, -z_near;
  plane[1] << K.fx, 0, K.cx - umin, 0;   // u >= umin
  plane[2] << -K.fx, 0, umax - K.cx, 0;  // u <= umax
  plane[3] << 0, K.fy, K.cy - vmin, 0;   // v >= vmin
  plane[4] << 0, -K.fy, vmax - K.cy, 0;  // v <= vmax
}

namespace {

ClipVertex crossing(const ClipVertex& in, double d_in, const ClipVertex& out, double d_out) {
  const double s = d_in / (d_in - d_out);
  return {in.p + s * (out.p - in.p), in.color + static_cast<float>(s) * (out.color - in.color)};
}

}  // namespace

int clip_triangle(const ClipVertex in[3], const ClipPlanes& planes,
                  ClipVertex out[kMaxClipVertices]) {
  ClipVertex buf[2][kMaxClipVertices];
  int n = 3;
  for (int i = 0; i < 3; ++i) buf[0][i] = in[i];
  int cur = 0;
  for (int k = 0; k < 5; ++k) {
    const ClipVertex* src = buf[cur];
    ClipVertex* dst = buf[1 - cur];
    int m = 0;
    for (int i = 0; i < n; ++i) {
      const ClipVertex& a = src[(i + n - 1) % n];  // previous
      const ClipVertex& b = src[i];
      const double da = planes.distance(k, a.p), db = planes.distance(k, b.p);
      const bool ina = da >= 0, inb = db >= 0;
      if (ina != inb) dst[m++] = ina ? crossing(a, da, b, db) : crossing(b, db, a, da);
      if (inb) dst[m++] = b;
    }
    n = m;
    cur = 1 - cur;
    if (n < 3) return 0;
  }
  for (int i = 0; i < n; ++i) out[i] = buf[cur][i];
  return n;
}

}  // namespace cullnet::render
