#include "geometry/rotations.hpp"

#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>

namespace pymeshpose {

template <typename T>
void special_polar_forward(const Array<T>& m, const Array<T>& rot) {
  check_shape(m, "R", {-1, 3, 3});
  const py::ssize_t B = m.shape(0);
  T* out = out_ptr(rot, "rot", {B, 3, 3});
  const T* in = m.data();
  for (py::ssize_t i = 0; i < 9 * B; ++i)
    require(std::isfinite(static_cast<double>(in[i])), "R: expected finite values, got NaN or inf");
  for (py::ssize_t b = 0; b < B; ++b) {
    Eigen::Matrix3d M;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) M(r, c) = static_cast<double>(in[9 * b + 3 * r + c]);
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
    if (svd.singularValues()[0] > 0) {
      Eigen::Matrix3d U = svd.matrixU();
      if (U.determinant() * svd.matrixV().determinant() < 0) U.col(2) *= -1;
      R = U * svd.matrixV().transpose();
    }
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) out[9 * b + 3 * r + c] = static_cast<T>(R(r, c));
  }
}

template void special_polar_forward<float>(const Array<float>&, const Array<float>&);
template void special_polar_forward<double>(const Array<double>&, const Array<double>&);

}  // namespace pymeshpose
