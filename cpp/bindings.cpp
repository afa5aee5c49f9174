// Declarations only: every kernel lives in its own cpp/<concern>/ file. Entry points used only by
// tests start with "_". Kernels run with the GIL released.
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>

#include "common/parallel.hpp"
#include "common/scratch.hpp"
#include "graph/chebconv.hpp"
#include "graph/laplacian.hpp"
#include "graph/sparse_mm.hpp"
#include "geometry/camera.hpp"
#include "common/simd.hpp"
#include "common/peak.hpp"
#include "geometry/procrustes.hpp"
#include "metrics/kdtree.hpp"
#include "models/centroid.hpp"
#include "metrics/pose_error.hpp"
#include "metrics/vsd.hpp"
#include "render/rasterizer.hpp"
#include "geometry/lifting.hpp"
#include "geometry/rotations.hpp"

namespace py = pybind11;
using namespace pybind11::literals;
using namespace pymeshpose;

namespace {

// KDTree<suffix> and CellLists<suffix> for one point dtype (suffix "64" or "32").
template <typename T>
void bind_metric_index(py::module_& m, const std::string& suffix) {
  const std::string tree = "KDTree" + suffix, bits = "float" + suffix;
  py::class_<KDTree<T>>(m, tree.c_str(), ("Exact nearest-neighbour index over (N, 3) " + bits + " points").c_str())
      .def(py::init<const Array<T>&>(), "points"_a.noconvert(), py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("size", &KDTree<T>::size)
      .def_property_readonly("_depth", &KDTree<T>::depth);
  py::class_<CellLists<T>>(m, ("CellLists" + suffix).c_str(),
                           ("Grid of exact nearest-point candidate lists over a " + tree).c_str())
      .def(py::init<const KDTree<T>&>(), "tree"_a, py::keep_alive<1, 2>(), py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("num_cells", &CellLists<T>::num_cells)
      .def_property_readonly("cell_size", &CellLists<T>::cell_size)
      .def_property_readonly("built", &CellLists<T>::built)
      .def_property_readonly("entries", &CellLists<T>::entries);
}

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "pymeshpose native core (Eigen kernels on numpy buffers)";
  m.def("set_num_threads", &set_num_threads, "n"_a);
  m.def("get_num_threads", &get_num_threads);
  m.def("empty_scratch_cache", &empty_scratch_cache, py::call_guard<py::gil_scoped_release>());
  m.def("_scratch_cached_bytes", &scratch_cached_bytes);
  // -- graph --
  m.def("mesh_edges", &mesh_edges, "faces"_a.noconvert(), "num_vertices"_a, "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("laplacian_csr", &laplacian_csr<float>, "edges"_a.noconvert(), "num_vertices"_a, "scale"_a, "shift"_a, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("laplacian_csr", &laplacian_csr<double>, "edges"_a.noconvert(), "num_vertices"_a, "scale"_a, "shift"_a, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("csr_largest_eigenvalue", &csr_largest_eigenvalue<float>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "tol"_a, "max_iter"_a, py::call_guard<py::gil_scoped_release>());
  m.def("csr_largest_eigenvalue", &csr_largest_eigenvalue<double>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "tol"_a, "max_iter"_a, py::call_guard<py::gil_scoped_release>());
  m.def("sparse_mm_forward", &sparse_mm_forward<float>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("sparse_mm_forward", &sparse_mm_forward<double>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("sparse_mm_backward", &sparse_mm_backward<float>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "grad_out"_a.noconvert(), "grad_x"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("sparse_mm_backward", &sparse_mm_backward<double>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "grad_out"_a.noconvert(), "grad_x"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- chebconv --
  m.def("cheb_conv_forward", &cheb_conv_forward<float>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "weight"_a.noconvert(), "bias"_a.noconvert(), "z"_a.noconvert(), "y"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("cheb_conv_forward", &cheb_conv_forward<double>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "weight"_a.noconvert(), "bias"_a.noconvert(), "z"_a.noconvert(), "y"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("cheb_conv_backward", &cheb_conv_backward<float>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "z"_a.noconvert(), "weight"_a.noconvert(), "grad_y"_a.noconvert(), "grad_x"_a.noconvert(), "grad_weight"_a.noconvert(), "grad_bias"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("cheb_conv_backward", &cheb_conv_backward<double>, "indptr"_a.noconvert(), "indices"_a.noconvert(), "values"_a.noconvert(), "x"_a.noconvert(), "z"_a.noconvert(), "weight"_a.noconvert(), "grad_y"_a.noconvert(), "grad_x"_a.noconvert(), "grad_weight"_a.noconvert(), "grad_bias"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("_allow_simd", &allow_simd, "allow"_a, py::call_guard<py::gil_scoped_release>());
  m.def("_fma_peak_gflops", &fma_peak_gflops, "seconds"_a, py::call_guard<py::gil_scoped_release>());
  // -- procrustes --
  m.def("procrustes_forward", &procrustes_forward<float>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "rot"_a.noconvert(), "aux"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_forward", &procrustes_forward<double>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "rot"_a.noconvert(), "aux"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_backward", &procrustes_backward<float>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "aux"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_src"_a.noconvert(), "grad_dst"_a.noconvert(), "grad_weights"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_backward", &procrustes_backward<double>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "aux"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_src"_a.noconvert(), "grad_dst"_a.noconvert(), "grad_weights"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- camera --
  m.def("ray_rotation_forward", &ray_rotation_forward<float>, "uv"_a.noconvert(), "K"_a.noconvert(), "rays"_a.noconvert(), "rot"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("ray_rotation_forward", &ray_rotation_forward<double>, "uv"_a.noconvert(), "K"_a.noconvert(), "rays"_a.noconvert(), "rot"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("ray_rotation_backward", &ray_rotation_backward<float>, "uv"_a.noconvert(), "K"_a.noconvert(), "grad_rays"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_uv"_a.noconvert(), "grad_K"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("ray_rotation_backward", &ray_rotation_backward<double>, "uv"_a.noconvert(), "K"_a.noconvert(), "grad_rays"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_uv"_a.noconvert(), "grad_K"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("project_points", &project_points<float>, "points"_a.noconvert(), "K"_a.noconvert(), "R"_a.noconvert(), "t"_a.noconvert(), "uv"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("project_points", &project_points<double>, "points"_a.noconvert(), "K"_a.noconvert(), "R"_a.noconvert(), "t"_a.noconvert(), "uv"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- rotations --
  m.def("special_polar_forward", &special_polar_forward<float>, "m"_a.noconvert(), "rot"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("special_polar_forward", &special_polar_forward<double>, "m"_a.noconvert(), "rot"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- lifting --
  m.def("mask_box_diagonal", &mask_box_diagonal<float, float>, "mask"_a.noconvert(), "threshold"_a, "out"_a.noconvert(), "min_fraction"_a = 0.0, py::call_guard<py::gil_scoped_release>());
  m.def("mask_box_diagonal", &mask_box_diagonal<double, double>, "mask"_a.noconvert(), "threshold"_a, "out"_a.noconvert(), "min_fraction"_a = 0.0, py::call_guard<py::gil_scoped_release>());
  m.def("mask_box_diagonal", &mask_box_diagonal<float, double>, "mask"_a.noconvert(), "threshold"_a, "out"_a.noconvert(), "min_fraction"_a = 0.0, py::call_guard<py::gil_scoped_release>());
  m.def("lift_mask_box", &lift_mask_box<float>, "R_allo"_a.noconvert(), "uv"_a.noconvert(), "box_diagonal"_a.noconvert(), "K"_a.noconvert(), "points"_a.noconvert(), "reference_distance"_a, "iterations"_a, "R"_a.noconvert(), "t"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("lift_mask_box", &lift_mask_box<double>, "R_allo"_a.noconvert(), "uv"_a.noconvert(), "box_diagonal"_a.noconvert(), "K"_a.noconvert(), "points"_a.noconvert(), "reference_distance"_a, "iterations"_a, "R"_a.noconvert(), "t"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("lift_network_outputs", &lift_network_outputs<float, float>, "R_allo"_a.noconvert(), "uv"_a.noconvert(), "mask"_a.noconvert(), "K"_a.noconvert(), "points"_a.noconvert(), "threshold"_a, "reference_distance"_a, "iterations"_a, "min_fraction"_a, "R_a"_a.noconvert(), "R"_a.noconvert(), "t"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("lift_network_outputs", &lift_network_outputs<double, double>, "R_allo"_a.noconvert(), "uv"_a.noconvert(), "mask"_a.noconvert(), "K"_a.noconvert(), "points"_a.noconvert(), "threshold"_a, "reference_distance"_a, "iterations"_a, "min_fraction"_a, "R_a"_a.noconvert(), "R"_a.noconvert(), "t"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- models --
  m.def("decode_centroid_forward", &decode_centroid_forward<float>, "heatmap"_a.noconvert(), "radius"_a, "uv"_a.noconvert(), "peak"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("decode_centroid_forward", &decode_centroid_forward<double>, "heatmap"_a.noconvert(), "radius"_a, "uv"_a.noconvert(), "peak"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- metrics --
  bind_metric_index<double>(m, "64");
  bind_metric_index<float>(m, "32");
  m.def("kdtree_nearest", &kdtree_nearest<double>, "tree"_a, "queries"_a.noconvert(), "out_dist"_a.noconvert(),
        "out_index"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("kdtree_nearest", &kdtree_nearest<float>, "tree"_a, "queries"_a.noconvert(), "out_dist"_a.noconvert(),
        "out_index"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_add", &pose_error_add<double>, "points"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_add", &pose_error_add<float>, "points"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_adi", &pose_error_adi<double>, "cells"_a, "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_adi", &pose_error_adi<float>, "cells"_a, "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_proj", &pose_error_proj<double>, "points"_a.noconvert(), "K"_a.noconvert(), "R_gt"_a.noconvert(),
        "t_gt"_a.noconvert(), "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(),
        py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_proj", &pose_error_proj<float>, "points"_a.noconvert(), "K"_a.noconvert(), "R_gt"_a.noconvert(),
        "t_gt"_a.noconvert(), "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(),
        py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_mssd", &pose_error_mssd<double>, "points"_a.noconvert(), "sym_R"_a.noconvert(),
        "sym_t"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(), "R_est"_a.noconvert(),
        "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_mssd", &pose_error_mssd<float>, "points"_a.noconvert(), "sym_R"_a.noconvert(),
        "sym_t"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(), "R_est"_a.noconvert(),
        "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_mspd", &pose_error_mspd<double>, "points"_a.noconvert(), "K"_a.noconvert(), "sym_R"_a.noconvert(),
        "sym_t"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(), "R_est"_a.noconvert(),
        "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_mspd", &pose_error_mspd<float>, "points"_a.noconvert(), "K"_a.noconvert(), "sym_R"_a.noconvert(),
        "sym_t"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(), "R_est"_a.noconvert(),
        "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("vsd_errors", &vsd_errors, "depth_test"_a.noconvert(), "depth_est"_a.noconvert(), "depth_gt"_a.noconvert(),
        "K"_a.noconvert(), "delta"_a, "diameter"_a, "taus"_a.noconvert(), "out"_a.noconvert(),
        py::call_guard<py::gil_scoped_release>());
  // -- render --
  m.def("rasterize", &rasterize<float>, "vertices"_a.noconvert(), "faces"_a.noconvert(), "vertex_offsets"_a.noconvert(),
        "face_offsets"_a.noconvert(), "rotations"_a.noconvert(), "translations"_a.noconvert(), "colors"_a.noconvert(),
        "normals"_a.noconvert(), "smooth"_a.noconvert(), "K"_a.noconvert(), "height"_a, "width"_a, "origin_x"_a,
        "origin_y"_a, "near"_a, "light"_a.noconvert(), "ambient"_a, "diffuse"_a, "background"_a.noconvert(),
        "rgb"_a.noconvert(), "depth"_a.noconvert(), "ids"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("rasterize", &rasterize<double>, "vertices"_a.noconvert(), "faces"_a.noconvert(), "vertex_offsets"_a.noconvert(),
        "face_offsets"_a.noconvert(), "rotations"_a.noconvert(), "translations"_a.noconvert(), "colors"_a.noconvert(),
        "normals"_a.noconvert(), "smooth"_a.noconvert(), "K"_a.noconvert(), "height"_a, "width"_a, "origin_x"_a,
        "origin_y"_a, "near"_a, "light"_a.noconvert(), "ambient"_a, "diffuse"_a, "background"_a.noconvert(),
        "rgb"_a.noconvert(), "depth"_a.noconvert(), "ids"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
}
