#include "geometry/rotations.hpp"

#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>

namespace pymeshpose {

void special_polar_3x3(const double* m, double* rot) {
  const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> M(m);
  Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R(rot);
  R.setIdentity();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(Eigen::Matrix3d(M), Eigen::ComputeFullU | Eigen::ComputeFullV);
  if (svd.singularValues()[0] > 0) {
    Eigen::Matrix3d U = svd.matrixU();
    if (U.determinant() * svd.matrixV().determinant() < 0) U.col(2) *= -1;
    R = U * svd.matrixV().transpose();
  }
}

template <typename T>
void special_polar_forward(const Array<T>& m, const Array<T>& rot) {
  check_shape(m, "R", {-1, 3, 3});
  const py::ssize_t B = m.shape(0);
  T* out = out_ptr(rot, "rot", {B, 3, 3});
  const T* in = m.data();
  for (py::ssize_t i = 0; i < 9 * B; ++i)
    require(std::isfinite(static_cast<double>(in[i])), "R: expected finite values, got NaN or inf");
  double M[9], R[9];
  for (py::ssize_t b = 0; b < B; ++b) {
    for (int k = 0; k < 9; ++k) M[k] = static_cast<double>(in[9 * b + k]);
    special_polar_3x3(M, R);
    for (int k = 0; k < 9; ++k) out[9 * b + k] = static_cast<T>(R[k]);
  }
}

template void special_polar_forward<float>(const Array<float>&, const Array<float>&);
template void special_polar_forward<double>(const Array<double>&, const Array<double>&);

}  // namespace pymeshpose
