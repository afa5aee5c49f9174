// Nearest rotation to 3x3 matrices (pymeshpose/geometry/rotations.py, orthonormalize):
//   M = U S V^T (JacobiSVD, in double),  d = det(U V^T),  R = U diag(1, 1, d) V^T;  M = 0 gives R = I.
// The same special polar factor as the Procrustes kernel's (cpp/geometry/procrustes.cpp).
#pragma once

#include "common/array.hpp"

namespace pymeshpose {

// One finite row-major 3x3 matrix m to its special polar factor rot (may not alias m).
void special_polar_3x3(const double* m, double* rot);

// m: (B, 3, 3) finite; writes rot (B, 3, 3). Throws std::invalid_argument (ValueError) on NaN/inf.
template <typename T>
void special_polar_forward(const Array<T>& m, const Array<T>& rot);

}  // namespace pymeshpose
