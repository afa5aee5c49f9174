#include "common/parallel.hpp"

#include <stdexcept>
#include <string>

namespace pymeshpose {

void set_num_threads(int n) {
  if (n < 1) throw std::invalid_argument("num_threads: expected an integer >= 1, got " + std::to_string(n));
  omp_set_num_threads(n);
}

int get_num_threads() { return omp_get_max_threads(); }

}  // namespace pymeshpose
