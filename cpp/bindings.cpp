// Declarations only: every kernel lives in its own cpp/<concern>/ file. Entry points used only by
// tests start with "_". Kernels run with the GIL released.
#include <pybind11/pybind11.h>

#include "common/parallel.hpp"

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
  // -- render --
}
