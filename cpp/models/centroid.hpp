// Sub-pixel peak of centroid heatmaps (pymeshpose/models/localizer.py, decode_centroid; formulas there):
// the argmax (row, col) (the first maximum in row-major order; a NaN counts as the maximum), then in
// the (2r + 1)^2 window around it the weighted least-squares fit of ln h by a + b u + c v + d u^2 + e v^2
// with weights h^2 over the pixels inside the map with h > 0, ridge 1e-9 max(diag) on the normal
// matrix; offset (-b / 2d, -c / 2e) when d, e < 0 and >= 5 pixels were usable, else 0; clamped to
// [-r, r]. Computed in double whatever T.
#pragma once

#include <cstdint>

#include "common/array.hpp"

namespace pymeshpose {

// heatmap: (B, H, W) with H, W >= 1; writes uv (B, 2) (u = column, v = row) and peak (B,).
template <typename T>
void decode_centroid_forward(const Array<T>& heatmap, int64_t radius, const Array<T>& uv, const Array<T>& peak);

}  // namespace pymeshpose
