// Thread count shared by every kernel. Python's pymeshpose.set_num_threads() sets it together with
// torch's, so the two never oversubscribe the cores. OpenMP is libgomp, the one torch also loads.
#pragma once

#include <omp.h>

namespace pymeshpose {

void set_num_threads(int n);
int get_num_threads();

}  // namespace pymeshpose
