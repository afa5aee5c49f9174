// The graph of a triangle mesh and its normalised Laplacian (the graph of the GraphCNN).
//
//   W_ij = 1 if vertices i != j share a face edge, else 0;   D = diag(sum_j W_ij);
//   L = I - D^{-1/2} W D^{-1/2}   (an isolated vertex, D_ii = 0, has a zero row in D^{-1/2} W D^{-1/2});
//   L~ = 2 L / lambda_max - I     (the Chebyshev-scaled Laplacian, spectrum in [-1, 1]).
#pragma once

#include <cstdint>

#include "common/array.hpp"

namespace pymeshpose {

// Writes the unique undirected edges of the faces (F, 3) int64 into out (3F, 2) int64 as (i, j) with
// i < j, sorted lexicographically, and returns their number E (rows E.. of out are left as they were).
// Repeated corners of a degenerate face make no edge (no self-loops). Every index must lie in
// [0, num_vertices).
int64_t mesh_edges(const Array<int64_t>& faces, int64_t num_vertices, const Array<int64_t>& out);

// Writes scale * L + shift * I of the graph with the given edges (E, 2) (i < j, strictly increasing
// as mesh_edges writes them) on num_vertices vertices as a CSR matrix with sorted columns and the
// diagonal always stored: indptr (V + 1,), indices (2E + V,), values (2E + V,).
template <typename T>
void laplacian_csr(const Array<int64_t>& edges, int64_t num_vertices, double scale, double shift,
                   const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values);

// The largest eigenvalue of a symmetric (n, n) CSR matrix, by Lanczos with full reorthogonalisation
// in double precision from a fixed start vector: it stops at the first Ritz value theta whose residual
// |beta_j s_j| <= tol * max(1, |theta|), or after max_iter steps (n steps give the exact value).
// theta <= lambda_max, and lambda_max - theta is at most that residual. Symmetry is not checked.
template <typename T>
double csr_largest_eigenvalue(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                              double tol, int64_t max_iter);

}  // namespace pymeshpose
