// Declarations only: every kernel lives in its own cpp/<concern>/ file. Entry points used only by
// tests start with "_". Kernels run with the GIL released.
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "common/parallel.hpp"
#include "geometry/procrustes.hpp"
#include "render/rasterizer.hpp"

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
  m.def("procrustes_forward", &procrustes_forward<float>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "rot"_a.noconvert(), "aux"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_forward", &procrustes_forward<double>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "rot"_a.noconvert(), "aux"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_backward", &procrustes_backward<float>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "aux"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_src"_a.noconvert(), "grad_dst"_a.noconvert(), "grad_weights"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  m.def("procrustes_backward", &procrustes_backward<double>, "src"_a.noconvert(), "dst"_a.noconvert(), "weights"_a.noconvert(), "aux"_a.noconvert(), "grad_rot"_a.noconvert(), "grad_src"_a.noconvert(), "grad_dst"_a.noconvert(), "grad_weights"_a.noconvert(), py::call_guard<py::gil_scoped_release>());
  // -- camera --
  // -- metrics --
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
