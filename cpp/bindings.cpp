// Declarations only: every kernel lives in its own cpp/<concern>/ file. Entry points used only by
// tests start with "_". Kernels run with the GIL released.
#include <pybind11/pybind11.h>

#include "common/parallel.hpp"
#include "metrics/kdtree.hpp"
#include "metrics/pose_error.hpp"

namespace py = pybind11;
using namespace pybind11::literals;
using namespace pymeshpose;

PYBIND11_MODULE(_core, m) {
  m.doc() = "pymeshpose native core (Eigen kernels on numpy buffers)";
  m.def("set_num_threads", &set_num_threads, "n"_a);
  m.def("get_num_threads", &get_num_threads);
  // -- graph --
  // -- chebconv --
  // -- procrustes --
  // -- camera --
  // -- metrics --
  py::class_<KDTree<double>>(m, "KDTree64", "Exact nearest-neighbour index over (N, 3) float64 points")
      .def(py::init<const Array<double>&>(), "points"_a.noconvert(), py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("size", &KDTree<double>::size)
      .def_property_readonly("_depth", &KDTree<double>::depth);
  py::class_<KDTree<float>>(m, "KDTree32", "Exact nearest-neighbour index over (N, 3) float32 points")
      .def(py::init<const Array<float>&>(), "points"_a.noconvert(), py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("size", &KDTree<float>::size)
      .def_property_readonly("_depth", &KDTree<float>::depth);
  m.def("kdtree_nearest", &kdtree_nearest<double>, "tree"_a, "queries"_a.noconvert(), "out_dist"_a.noconvert(),
        "out_index"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("kdtree_nearest", &kdtree_nearest<float>, "tree"_a, "queries"_a.noconvert(), "out_dist"_a.noconvert(),
        "out_index"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_add", &pose_error_add<double>, "points"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_add", &pose_error_add<float>, "points"_a.noconvert(), "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_adi", &pose_error_adi<double>, "tree"_a, "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_adi", &pose_error_adi<float>, "tree"_a, "R_gt"_a.noconvert(), "t_gt"_a.noconvert(),
        "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_proj", &pose_error_proj<double>, "points"_a.noconvert(), "K"_a.noconvert(), "R_gt"_a.noconvert(),
        "t_gt"_a.noconvert(), "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(),
        py::call_guard<py::gil_scoped_release>());
  m.def("pose_error_proj", &pose_error_proj<float>, "points"_a.noconvert(), "K"_a.noconvert(), "R_gt"_a.noconvert(),
        "t_gt"_a.noconvert(), "R_est"_a.noconvert(), "t_est"_a.noconvert(), "out"_a.noconvert(),
        py::call_guard<py::gil_scoped_release>());
  // -- render --
}
