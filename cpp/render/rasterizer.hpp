// Z-buffer triangle rasteriser: RGB, depth and instance ids of several posed meshes in one image.
//
// Projection (OpenCV / BOP pinhole): x_cam = R x_model + t (mm), u = (fx x + s y) / z + cx,
// v = fy y / z + cy; the canvas pixel (row i, column j) has its centre at image coordinates
// (u, v) = (j + origin_x, i + origin_y). A pixel is covered by a triangle iff its centre lies
// inside the projected triangle; centres exactly on an edge go to the triangle for which that edge
// is a top or left edge (the Direct3D rule), so triangles sharing an edge neither overlap nor leave
// gaps. Vertices snap to 1/256 px and the coverage test is exact integer arithmetic. Large frames
// use get_num_threads() threads over interleaved row blocks; the result does not depend on it.
#pragma once

#include <cstdint>
#include <optional>

#include "common/array.hpp"

namespace pymeshpose {

// Largest canvas accepted (each side, and the pixel count): a wrong size gives an error instead of
// exhausting memory. 2^26 px is 8192 x 8192.
constexpr int64_t kRenderMaxSide = 16384;
constexpr int64_t kRenderMaxPixels = int64_t(1) << 26;
constexpr int64_t kRenderMaxOrigin = int64_t(1) << 24;

// Renders N objects packed back to back: object k owns vertices [vertex_offsets[k],
// vertex_offsets[k+1]) and faces [face_offsets[k], face_offsets[k+1]); its faces index its own
// vertices (0-based). Arguments (T = float or double):
//   vertices (V, 3) T mm model frame; faces (F, 3) int64; vertex_offsets, face_offsets (N + 1,)
//   rotations (N, 3, 3), translations (N, 3) double mm: x_cam = R x + t
//   colors (V, 3) T in [0, 1] or None (white); normals (V, 3) T model frame with smooth (N,) uint8
//   (1: interpolate the object's vertex normals, 0: flat face normals), or both None (flat)
//   K (3, 3) double, [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0
//   origin_x, origin_y: image pixel of the canvas pixel (0, 0); near > 0 mm: clipping plane z = near
//   light (3,) camera frame; shade = ambient + diffuse |n . l / |l||, n the unit surface normal
//   background (3,) uint8 RGB of empty pixels
// Outputs (None: not computed), all written completely:
//   rgb (H, W, 3) uint8 = round(255 clamp(colour * shade, 0, 1))
//   depth (H, W) float32 z in mm of the nearest surface, 0 where empty
//   ids (H, W) int32 index k of the nearest object, -1 where empty
template <typename T>
void rasterize(const Array<T>& vertices, const Array<int64_t>& faces, const Array<int64_t>& vertex_offsets,
               const Array<int64_t>& face_offsets, const Array<double>& rotations,
               const Array<double>& translations, const std::optional<Array<T>>& colors,
               const std::optional<Array<T>>& normals, const std::optional<Array<uint8_t>>& smooth,
               const Array<double>& K, int64_t height, int64_t width, int64_t origin_x, int64_t origin_y,
               double near, const Array<double>& light, double ambient, double diffuse,
               const Array<uint8_t>& background, const std::optional<Array<uint8_t>>& rgb,
               const std::optional<Array<float>>& depth, const std::optional<Array<int32_t>>& ids);

}  // namespace pymeshpose
