#include "graph/chebconv.hpp"

#include <algorithm>
#include <cstring>
#include <optional>
#include <type_traits>
#include <vector>

#include "common/gemm.hpp"
#include "common/parallel.hpp"
#include "common/reduce.hpp"
#include "common/scratch.hpp"
#include "common/simd.hpp"
#include "graph/sparse_mm.hpp"

namespace pymeshpose {

namespace {

using gemm::add_transposed_product;
using gemm::kMR;
using gemm::kSumChunk;
using gemm::product_rows;
using gemm::Rhs;

// ---- SIMD dispatch ---------------------------------------------------------------------------------
// On a CPU with AVX2 and FMA (common/simd.hpp), the float recursion step runs a copy compiled for that
// target only; the dense products are common/gemm.hpp's. double, and other CPUs, use plain loops.

// One step of a Chebyshev recursion for the rows r = b * V + i in [r0, r1), over f features:
//   dst[r] = (init ? init[r - r0] : 0) + alpha * sum_p a_ip src[b * V + j_p] - (prev ? prev[r] : 0)
// Each array is addressed as base + row * stride. prev may be dst itself (an in-place update: a row
// of prev is read before that row of dst is written); src never overlaps dst.
template <typename T>
void recurrence_rows_baseline(const CsrView<T>& a, int64_t vertices, int64_t f, T alpha, const T* src,
                              int64_t src_stride, T* dst, int64_t dst_stride, const T* init, int64_t init_stride,
                              const T* prev, int64_t prev_stride, int64_t r0, int64_t r1) {
  if (r0 >= r1) return;                             // also V = 0: no division by zero below
  int64_t item = r0 / vertices, i = r0 % vertices;  // r = item * vertices + i, advanced without divisions
  for (int64_t r = r0; r < r1; ++r, i = i + 1 == vertices ? (++item, 0) : i + 1) {
    T* d = dst + r * dst_stride;
    const T* in = init ? init + (r - r0) * init_stride : nullptr;
    const T* q = prev ? prev + r * prev_stride : nullptr;
    for (int64_t c = 0; c < f; ++c) d[c] = (in ? in[c] : T(0)) - (q ? q[c] : T(0));
    const T* base = src + item * vertices * src_stride;
    for (int64_t p = a.indptr[i]; p < a.indptr[i + 1]; ++p) {
      const T v = alpha * a.values[p];
      const T* __restrict s = base + a.indices[p] * src_stride;
#pragma omp simd
      for (int64_t c = 0; c < f; ++c) d[c] += v * s[c];
    }
  }
}

#if PYMESHPOSE_X86_SIMD
// A block of W * 8 features of one row, summed in W registers over all its neighbours and stored once.
template <int W>
__attribute__((target("avx2,fma"), always_inline)) inline void recurrence_block_avx2(
    const CsrView<float>& a, int64_t p0, int64_t p1, float alpha, const float* base, int64_t src_stride, int64_t c0,
    float* d, const float* in, const float* q) {
  __m256 s[W];
  for (int w = 0; w < W; ++w) s[w] = in ? _mm256_loadu_ps(in + c0 + 8 * w) : _mm256_setzero_ps();
  if (q)
    for (int w = 0; w < W; ++w) s[w] = _mm256_sub_ps(s[w], _mm256_loadu_ps(q + c0 + 8 * w));
  for (int64_t p = p0; p < p1; ++p) {
    const __m256 v = _mm256_set1_ps(alpha * a.values[p]);
    const float* x = base + a.indices[p] * src_stride + c0;
    for (int w = 0; w < W; ++w) s[w] = _mm256_fmadd_ps(v, _mm256_loadu_ps(x + 8 * w), s[w]);
  }
  for (int w = 0; w < W; ++w) _mm256_storeu_ps(d + c0 + 8 * w, s[w]);
}

// The last N (1 to 7) features of a row: N scalar sums over one pass of the neighbours (a narrow row,
// e.g. F = 3 in the output-space form of a layer to 3D coordinates, would otherwise take N passes).
// Not masked AVX loads: on AMD Zen they made the F = 3 recurrence slower than these scalar sums.
template <int N>
__attribute__((target("avx2,fma"), always_inline)) inline void recurrence_tail(const CsrView<float>& a, int64_t p0,
                                                                               int64_t p1, float alpha,
                                                                               const float* base, int64_t src_stride,
                                                                               int64_t c0, float* d, const float* in,
                                                                               const float* q) {
  float s[N];
  for (int c = 0; c < N; ++c) s[c] = (in ? in[c0 + c] : 0.0f) - (q ? q[c0 + c] : 0.0f);
  for (int64_t p = p0; p < p1; ++p) {
    const float v = alpha * a.values[p];
    const float* x = base + a.indices[p] * src_stride + c0;
    for (int c = 0; c < N; ++c) s[c] += v * x[c];
  }
  for (int c = 0; c < N; ++c) d[c0 + c] = s[c];
}

// The float recurrence step with AVX2 + FMA. No software prefetch of the next row's neighbour rows:
// it cost more load slots than it saved (one step at B=8, 64 wide: 0.30 -> 0.23 ms without it at V=642,
// 1.46 -> 1.32 at V=2562, 6.75 -> 6.34 at V=10242).
__attribute__((target("avx2,fma"))) void recurrence_rows_avx2(const CsrView<float>& a, int64_t vertices, int64_t f,
                                                              float alpha, const float* src, int64_t src_stride,
                                                              float* dst, int64_t dst_stride, const float* init,
                                                              int64_t init_stride, const float* prev,
                                                              int64_t prev_stride, int64_t r0, int64_t r1) {
  // r = item * vertices + i, advanced without divisions (two 64-bit divisions per row cost more than
  // the row's arithmetic at V = 642); no rows (V = 0 among them) must not reach the division
  if (r0 >= r1) return;
  int64_t item = r0 / vertices, i = r0 % vertices;
  for (int64_t r = r0; r < r1; ++r, i = i + 1 == vertices ? (++item, 0) : i + 1) {
    float* d = dst + r * dst_stride;
    const float* in = init ? init + (r - r0) * init_stride : nullptr;
    const float* q = prev ? prev + r * prev_stride : nullptr;
    const float* base = src + item * vertices * src_stride;
    const int64_t p0 = a.indptr[i], p1 = a.indptr[i + 1];
    int64_t c0 = 0;
    // one pass over the neighbours per 64, 32, 16 and 8 features (f = 32 in one pass, not four)
    for (; c0 + 64 <= f; c0 += 64) recurrence_block_avx2<8>(a, p0, p1, alpha, base, src_stride, c0, d, in, q);
    if (c0 + 32 <= f) recurrence_block_avx2<4>(a, p0, p1, alpha, base, src_stride, c0, d, in, q), c0 += 32;
    if (c0 + 16 <= f) recurrence_block_avx2<2>(a, p0, p1, alpha, base, src_stride, c0, d, in, q), c0 += 16;
    if (c0 + 8 <= f) recurrence_block_avx2<1>(a, p0, p1, alpha, base, src_stride, c0, d, in, q), c0 += 8;
    switch (f - c0) {  // the last f % 8 features: one pass over the neighbours, in registers
      case 1: recurrence_tail<1>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 2: recurrence_tail<2>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 3: recurrence_tail<3>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 4: recurrence_tail<4>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 5: recurrence_tail<5>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 6: recurrence_tail<6>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      case 7: recurrence_tail<7>(a, p0, p1, alpha, base, src_stride, c0, d, in, q); break;
      default: break;
    }
  }
}
#endif

template <typename T>
void recurrence_rows(const CsrView<T>& a, int64_t vertices, int64_t f, T alpha, const T* src, int64_t src_stride,
                     T* dst, int64_t dst_stride, const T* init, int64_t init_stride, const T* prev,
                     int64_t prev_stride, int64_t r0, int64_t r1) {
#if PYMESHPOSE_X86_SIMD
  if constexpr (std::is_same<T, float>::value)
    if (use_simd<T>()) {
      recurrence_rows_avx2(a, vertices, f, alpha, src, src_stride, dst, dst_stride, init, init_stride, prev,
                           prev_stride, r0, r1);
      return;
    }
#endif
  recurrence_rows_baseline(a, vertices, f, alpha, src, src_stride, dst, dst_stride, init, init_stride, prev,
                           prev_stride, r0, r1);
}



// T_1 .. T_{K-1} of `src` (rows of f features, row stride src_stride) stacked per row into `out` (row
// stride (K-1) f, T_k in block k - 1), for the rows [begin, end) of this thread: T_1 = A src,
// T_k = 2 A T_{k-1} - T_{k-2}. Called by every thread of a parallel region (or outside one): a row's
// T_k needs the T_{k-1} of neighbours another thread may compute, hence a barrier between steps.
template <typename T>
void chebyshev_terms(const CsrView<T>& a, int64_t vertices, int64_t f, int64_t nk, const T* src, int64_t src_stride,
                     T* out, int64_t begin, int64_t end) {
  const int64_t ks = (nk - 1) * f;
  const auto term = [&](int64_t k) -> const T* { return k == 0 ? src : out + (k - 1) * f; };
  const auto stride = [&](int64_t k) { return k == 0 ? src_stride : ks; };
  for (int64_t k = 1; k < nk; ++k) {
    if (k >= 2) {
#pragma omp barrier
    }
    recurrence_rows(a, vertices, f, T(k == 1 ? 1 : 2), term(k - 1), stride(k - 1), out + (k - 1) * f, ks,
                    static_cast<const T*>(nullptr), 0, k >= 2 ? term(k - 2) : nullptr, k >= 2 ? stride(k - 2) : 0,
                    begin, end);
  }
}

// The output-space recursions run on F_out-wide rows, 3 for a layer to 3D coordinates: one row per
// (item, vertex) would visit each neighbour for 3 numbers. With the batch folded into the row, a
// vertex's row holds the F_out features of all B items (B*F_out numbers, vectorised) and each neighbour
// is visited once for all of them. fold_batch writes that layout for the vertices [v0, v1):
// dst[v * dst_stride + b * w + c] = src[(b * V + v) * src_stride + c] for c < w; unfold_batch is the
// inverse. B = 1 needs neither: its rows are already per vertex.
//
// fold_copy moves one (item, vertex) row's w numbers to or from its place in a folded vertex row; W > 0 is w known at
// compile time (a memcpy of constant size is inlined: the library call that a 3-number copy made cost
// ~8% of a 64 -> 3 forward at V = 2562).
template <int W, bool Unfold, typename T>
void fold_copy(const T* src, int64_t src_stride, int64_t nb, int64_t nv, int64_t w, T* dst, int64_t dst_stride,
               int64_t v0, int64_t v1) {
  const int64_t n = W > 0 ? W : w;
  for (int64_t v = v0; v < v1; ++v)
    for (int64_t b = 0; b < nb; ++b) {
      const T* from = Unfold ? src + v * src_stride + b * n : src + (b * nv + v) * src_stride;
      T* to = Unfold ? dst + (b * nv + v) * dst_stride : dst + v * dst_stride + b * n;
      if constexpr (W > 0)
        std::memcpy(to, from, sizeof(T) * W);
      else
        std::copy_n(from, n, to);
    }
}

template <bool Unfold, typename T>
void fold_dispatch(const T* src, int64_t src_stride, int64_t nb, int64_t nv, int64_t w, T* dst, int64_t dst_stride,
                   int64_t v0, int64_t v1) {
  switch (w) {
    case 1: return fold_copy<1, Unfold>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
    case 2: return fold_copy<2, Unfold>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
    case 3: return fold_copy<3, Unfold>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
    case 4: return fold_copy<4, Unfold>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
    default: return fold_copy<0, Unfold>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
  }
}

template <typename T>
void fold_batch(const T* src, int64_t src_stride, int64_t nb, int64_t nv, int64_t w, T* dst, int64_t dst_stride,
                int64_t v0, int64_t v1) {
  fold_dispatch<false>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
}

template <typename T>
void unfold_batch(const T* src, int64_t src_stride, int64_t nb, int64_t nv, int64_t w, T* dst, int64_t dst_stride,
                  int64_t v0, int64_t v1) {
  fold_dispatch<true>(src, src_stride, nb, nv, w, dst, dst_stride, v0, v1);
}

// An output array, or nullptr when the caller passed a (0,) array for "not needed".
template <typename T>
T* optional_out(const Array<T>& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  if (a.ndim() == 1 && a.shape(0) == 0 && shape.size() != 1) return nullptr;
  return out_ptr(a, name, shape);
}

// The output-space backward pass (chebconv.hpp): S_1 .. S_{K-1} by the recursion on grad_y with L~^T
// (F_out wide), then grad_x = [grad_y | S] [W^T] and grad_W from [grad_y | S]^T x, both with the same
// two-block left operands as the input-space forward pass. xp is read only for gw.
template <typename T>
void cheb_conv_backward_output_space(const CsrView<T>& lap, int64_t nb, int64_t nv, int64_t fin, int64_t fout,
                                     int64_t nk, const T* w, const T* gy, const T* xp, T* gx, T* gw, T* gb) {
  const int64_t rows = nb * nv, kq = nk * fout, ks = (nk - 1) * fout;
  const CsrMatrix<T> lap_t = gx || gw ? transpose(lap) : CsrMatrix<T>{};
  const CsrView<T> lt = lap_t.view();
  const ScratchBuffer sbuf = gx || gw ? scratch<T>(static_cast<size_t>(rows * ks)) : ScratchBuffer();
  T* sp = sbuf.as<T>();
  if (sp) advise_huge_pages(sp, sizeof(T) * rows * ks);
  // For B > 1 the recursion runs with the batch folded into each vertex's row (fold_batch): on
  // G[v, b * F_out + c] = grad_y[b * V + v, c] into SF[v, k - 1, b * F_out + c] = S_k[b * V + v, c],
  // which is then unfolded into S (rows x (K-1)*F_out) for the products.
  const bool fold = nb > 1 && (gx || gw);
  const int64_t fb = nb * fout;
  const ScratchBuffer fbuf = fold ? scratch<T>(static_cast<size_t>(rows * (fout + ks))) : ScratchBuffer();
  T* gf = fbuf.as<T>();
  T* sf = fold ? gf + rows * fout : nullptr;
  if (gx) advise_huge_pages(gx, sizeof(T) * rows * fin);
  // [W_0^T; ...; W_{K-1}^T] (K*F_out x F_in): row k*F_out + j, column p is W[k, p, j]
  std::optional<Rhs<T>> wt;
  if (gx) {
    std::vector<T> wts(static_cast<size_t>(kq * fin));  // built first, without divisions per element
    for (int64_t k = 0; k < nk; ++k)
      for (int64_t p = 0; p < fin; ++p)
        for (int64_t j = 0; j < fout; ++j) wts[(k * fout + j) * fin + p] = w[(k * fin + p) * fout + j];
    wt.emplace(kq, fin, [&](int64_t p, int64_t j) { return wts[p * fin + j]; }, nullptr);
  }
  const RowBlocks blocks(rows);
  std::vector<RowMatrix<T>> partial_w(gw ? blocks.count : 0);  // (K*F_out x F_in): [grad_y | S]^T x
  std::vector<Eigen::Matrix<T, 1, Eigen::Dynamic>> partial_b(gb ? blocks.count : 0);
  const double flops = 4.0 * rows * kq * fin + 2.0 * nb * (nk - 1) * lap.nnz() * fout;
  run_threads(flops, [&](int tid, int nt) {
    const Rows own = thread_rows(rows, tid, nt);
    const int64_t n = own.end - own.begin;
    const Rows mine = thread_rows(blocks.count, tid, nt);  // this thread's blocks of the row sums
    if (gb) block_column_sums(gy, fout, blocks, mine, partial_b);
    if (fold) {
      const Rows vs = thread_rows(nv, tid, nt);
      fold_batch(gy, fout, nb, nv, fout, gf, fb, vs.begin, vs.end);
#pragma omp barrier
      chebyshev_terms(lt, nv, fb, nk, static_cast<const T*>(gf), fb, sf, vs.begin, vs.end);  // S_1 .. S_{K-1}
      for (int64_t k = 1; k < nk; ++k)
        unfold_batch(static_cast<const T*>(sf + (k - 1) * fb), (nk - 1) * fb, nb, nv, fout, sp + (k - 1) * fout, ks,
                     vs.begin, vs.end);
      // the products read rows of S that other threads unfolded
#pragma omp barrier
    } else if (gx || gw) {
      chebyshev_terms(lt, nv, fout, nk, gy, fout, sp, own.begin, own.end);  // S_1 .. S_{K-1}
      // grad_x's products read only this thread's rows of S, but grad_W's fixed row blocks are not
      // this thread's rows: they read rows of S that other threads wrote.
      if (gw) {
#pragma omp barrier
      }
    }
    if (gx)
      product_rows(n, gy + own.begin * fout, fout, fout, sp + own.begin * ks, ks, *wt,
                   static_cast<const T*>(nullptr), gx + own.begin * fin);
    if (gw) {
      std::vector<T> scratch;
      for (int64_t q = mine.begin; q < mine.end; ++q) {
        const Rows r = blocks.block(q);
        partial_w[q].setZero(kq, fin);
        add_transposed_product(gy + r.begin * fout, fout, fout, sp + r.begin * ks, ks, ks, xp + r.begin * fin,
                               r.end - r.begin, fin, partial_w[q].data(), scratch);
      }
    }
    if (gw || gb) {
#pragma omp barrier
      if (gw) {  // grad_W[k, p, j] = sum over threads of partial (k*F_out + j, p), a thread per (k, p) rows
        const Rows e = thread_rows(nk * fin, tid, nt);
        for (int64_t kp = e.begin; kp < e.end; ++kp) {
          const int64_t k = kp / fin, p = kp % fin;
          for (int64_t j = 0; j < fout; ++j) {
            const int64_t src = (k * fout + j) * fin + p;
            T s = 0;
            for (int64_t t = 0; t < blocks.count; ++t) s += partial_w[t].data()[src];
            gw[kp * fout + j] = s;
          }
        }
      }
      if (gb) sum_partials(fout, blocks.count, tid, nt, [&](int64_t t, int64_t q) { return partial_b[t][q]; }, gb);
    }
  });
}

}  // namespace

template <typename T>
void cheb_conv_forward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                       const Array<T>& x, const Array<T>& weight, const Array<T>& bias, const Array<T>& z,
                       const Array<T>& y) {
  check_shape(x, "x", {-1, -1, -1});
  check_shape(weight, "weight", {-1, x.shape(2), -1});
  const int64_t nb = x.shape(0), nv = x.shape(1), fin = x.shape(2);
  const int64_t nk = weight.shape(0), fout = weight.shape(2);
  require(nk >= 1, "weight: expected K >= 1 Chebyshev terms, got " + std::to_string(nk));
  const CsrView<T> lap = check_csr(indptr, indices, values, nv, "lap");
  require(lap.rows == nv, "lap: expected " + std::to_string(nv) + " rows (the vertices of x), got " +
                              std::to_string(lap.rows));
  check_shape(bias, "bias", {-1});
  require(bias.shape(0) == 0 || bias.shape(0) == fout, "bias: expected shape (" + std::to_string(fout) +
                                                           ",) or (0,), got " + shape_string(bias));
  const bool has_bias = bias.shape(0) == fout && fout > 0;
  // the values of the constant operands (O(K F_in F_out), negligible next to the product; in Python,
  // torch.isfinite(...).all() cost ~50 us per operand)
  require(all_finite(weight.data(), weight.size()), "weight: expected finite values, got NaN or inf");
  require(all_finite(bias.data(), bias.size()), "bias: expected finite values, got NaN or inf");
  const int64_t rows = nb * nv;
  const T* xp = x.data();
  const T* wp = weight.data();
  const T* bp = has_bias ? bias.data() : nullptr;
  if (cheb_conv_output_space(nk, fin, fout)) {
    require(z.ndim() == 1 && z.shape(0) == 0,
            "z: expected shape (0,) (F_out < F_in: the output-space form keeps no Z), got " + shape_string(z));
    T* yp = out_ptr(y, "y", {nb, nv, fout});
    advise_huge_pages(yp, sizeof(T) * y.size());
    // Q = x [W_0 | ... | W_{K-1}] (rows x K*F_out), the bias added to its Q_0 block; then Clenshaw's
    // recurrence b_k = Q_k + 2 L~ b_{k+1} - b_{k+2} (b_K = b_{K+1} = 0) overwrites block k of Q with b_k
    // for k = K-1 .. 1, and y = Q_0 + L~ b_1 - b_2.
    const int64_t kq = nk * fout;
    std::vector<T> bias_q(has_bias ? static_cast<size_t>(kq) : 0, T(0));
    if (has_bias) std::copy(bp, bp + fout, bias_q.begin());
    // [W_0 | ... | W_{K-1}] (F_in x K*F_out) built first: a getter with j / F_out, j % F_out per element
    // cost ~0.1 ms in integer divisions, a third of a forward at B = 1, V = 642, 64 -> 32
    std::vector<T> wcat(static_cast<size_t>(fin * kq));
    for (int64_t k = 0; k < nk; ++k)
      for (int64_t p = 0; p < fin; ++p)
        std::copy_n(wp + (k * fin + p) * fout, fout, wcat.begin() + p * kq + k * fout);
    const Rhs<T> wq(fin, kq, [&](int64_t p, int64_t j) { return wcat[p * kq + j]; }, has_bias ? bias_q.data() : nullptr);
    const ScratchBuffer qbuf = scratch<T>(static_cast<size_t>(rows * kq));
    T* q = qbuf.as<T>();
    advise_huge_pages(q, sizeof(T) * rows * kq);
    // The recurrence runs on P: Q itself for B = 1, else Q with the batch folded into each vertex's row
    // (fold_batch): P[v, k, b * F_out + c] = Q[b * V + v, k * F_out + c], rows of K*B*F_out numbers.
    const bool fold = nb > 1;
    const int64_t fb = nb * fout, kp = nk * fb;  // = F_out and K*F_out when not folded
    const ScratchBuffer pbuf = fold ? scratch<T>(static_cast<size_t>(rows * kq)) : ScratchBuffer();
    T* pq = fold ? pbuf.as<T>() : q;
    const double flops = 2.0 * nb * (nk - 1) * lap.nnz() * fout + 2.0 * rows * nk * fin * fout;
    run_threads(flops, [&](int tid, int nt) {
      const Rows own = thread_rows(rows, tid, nt);
      product_rows(own.end - own.begin, xp + own.begin * fin, fin, fin, static_cast<const T*>(nullptr), 0, wq,
                   has_bias ? bias_q.data() : nullptr, q + own.begin * kq);
      // the recurrence's rows: this thread's vertices (folded) or its (item, vertex) rows
      const Rows rec = fold ? thread_rows(nv, tid, nt) : own;
      if (fold) {
#pragma omp barrier
        for (int64_t k = 0; k < nk; ++k) fold_batch(q + k * fout, kq, nb, nv, fout, pq + k * fb, kp, rec.begin, rec.end);
      }
      for (int64_t k = nk - 2; k >= 0; --k) {
        // a row's b_k needs the b_{k+1} (or Q_{K-1}) of neighbours another thread may have written
#pragma omp barrier
        const bool to_y = k == 0 && !fold;  // folded, y = b_0 lands in block 0 of P first
        recurrence_rows(lap, nv, fb, T(k == 0 ? 1 : 2), pq + (k + 1) * fb, kp, to_y ? yp : pq + k * fb,
                        to_y ? fout : kp, static_cast<const T*>(pq + rec.begin * kp + k * fb), kp,
                        k + 2 < nk ? pq + (k + 2) * fb : nullptr, kp, rec.begin, rec.end);
      }
      // this thread's vertices of block 0 are its own: no barrier before unfolding them into y
      if (fold) unfold_batch(static_cast<const T*>(pq), kp, nb, nv, fout, yp, fout, rec.begin, rec.end);
    });
    return;
  }
  T* zp = out_ptr(z, "z", {nb, nv, nk - 1, fin});
  T* yp = out_ptr(y, "y", {nb, nv, fout});
  advise_huge_pages(zp, sizeof(T) * z.size());
  advise_huge_pages(yp, sizeof(T) * y.size());
  const int64_t kz = (nk - 1) * fin;  // Z's row: T_1 .. T_{K-1} of one vertex
  const double flops = 2.0 * nb * (nk - 1) * lap.nnz() * fin + 2.0 * rows * nk * fin * fout;
  const Rhs<T> wf(nk * fin, fout, [&](int64_t p, int64_t j) { return wp[p * fout + j]; }, bp);
  run_threads(flops, [&](int tid, int nt) {
    const Rows own = thread_rows(rows, tid, nt);
    chebyshev_terms(lap, nv, fin, nk, xp, fin, zp, own.begin, own.end);  // T_k in block k - 1 of Z; T_0 is x
    // Only this thread's rows of Z enter its block of the product: no barrier needed.
    product_rows(own.end - own.begin, xp + own.begin * fin, fin, fin, zp + own.begin * kz, kz, wf, bp,
                 yp + own.begin * fout);
  });
}

template <typename T>
void cheb_conv_backward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                        const Array<T>& x, const Array<T>& z, const Array<T>& weight, const Array<T>& grad_y,
                        const Array<T>& grad_x, const Array<T>& grad_weight, const Array<T>& grad_bias) {
  check_shape(grad_y, "grad_y", {-1, -1, -1});
  check_shape(weight, "weight", {-1, -1, grad_y.shape(2)});
  const int64_t nb = grad_y.shape(0), nv = grad_y.shape(1), fout = grad_y.shape(2);
  const int64_t nk = weight.shape(0), fin = weight.shape(1);
  require(nk >= 1, "weight: expected K >= 1 Chebyshev terms, got " + std::to_string(nk));
  const T* w = weight.data();
  const T* gy = grad_y.data();
  const CsrView<T> lap = check_csr(indptr, indices, values, nv, "lap");
  require(lap.rows == nv, "lap: expected " + std::to_string(nv) + " rows (the vertices of grad_y), got " +
                              std::to_string(lap.rows));
  T* gx = optional_out(grad_x, "grad_x", {nb, nv, fin});
  T* gw = optional_out(grad_weight, "grad_weight", {nk, fin, fout});
  T* gb = grad_bias.ndim() == 1 && grad_bias.shape(0) == 0 && fout > 0 ? nullptr
                                                                     : out_ptr(grad_bias, "grad_bias", {fout});
  if (cheb_conv_output_space(nk, fin, fout)) {
    require(z.ndim() == 1 && z.shape(0) == 0,
            "z: expected shape (0,) (F_out < F_in: the output-space form keeps no Z), got " + shape_string(z));
    cheb_conv_backward_output_space(lap, nb, nv, fin, fout, nk, w, gy, gw ? in_ptr(x, "x", {nb, nv, fin}) : nullptr,
                                    gx, gw, gb);
    return;
  }
  // x and Z are read only for grad_weight; otherwise the caller need not have kept them.
  const T* xp = gw ? in_ptr(x, "x", {nb, nv, fin}) : nullptr;
  const T* zp = gw ? in_ptr(z, "z", {nb, nv, nk - 1, fin}) : nullptr;
  const int64_t rows = nb * nv, kf = nk * fin, kz = (nk - 1) * fin;

  // A_k overwrites A_{k+2} in place (row by row), so two buffers suffice: A_k for even k in grad_x
  // (where A_0 must end), for odd k in one scratch buffer.
  CsrMatrix<T> lap_t;
  ScratchBuffer work;
  T* buf[2] = {gx, nullptr};
  if (gx && nk > 1) {
    lap_t = transpose(lap);
    work = scratch<T>(static_cast<size_t>(rows * fin));
    buf[1] = work.as<T>();
    advise_huge_pages(buf[1], sizeof(T) * rows * fin);
  }
  if (gx) advise_huge_pages(gx, sizeof(T) * rows * fin);
  const CsrView<T> lt = lap_t.view();
  const RowBlocks blocks(rows);
  std::vector<RowMatrix<T>> partial_w(gw ? blocks.count : 0);
  std::vector<Eigen::Matrix<T, 1, Eigen::Dynamic>> partial_b(gb ? blocks.count : 0);
  std::vector<Rhs<T>> wt;  // W_k^T (F_out x F_in) for grad_y W_k^T
  if (gx) {
    wt.reserve(static_cast<size_t>(nk));
    for (int64_t k = 0; k < nk; ++k)
      wt.emplace_back(fout, fin, [&](int64_t p, int64_t j) { return w[(k * fin + j) * fout + p]; }, nullptr);
  }
  const double flops = 4.0 * rows * kf * fout + 2.0 * nb * (nk - 1) * lap.nnz() * fin;
  run_threads(flops, [&](int tid, int nt) {
    const Rows own = thread_rows(rows, tid, nt);
    const Rows mine = thread_rows(blocks.count, tid, nt);  // this thread's blocks of the row sums
    if (gw) {
      // grad_W = [x | Z]^T grad_y: the T_0 block from x, the others from Z
      std::vector<T> scratch;
      for (int64_t q = mine.begin; q < mine.end; ++q) {
        const Rows r = blocks.block(q);
        partial_w[q].setZero(kf, fout);
        add_transposed_product(xp + r.begin * fin, fin, fin, zp + r.begin * kz, kz, kz, gy + r.begin * fout,
                               r.end - r.begin, fout, partial_w[q].data(), scratch);
      }
    }
    if (gb) block_column_sums(gy, fout, blocks, mine, partial_b);
    if (gx) {
      // Row blocks small enough that the block of grad_y W_k^T is still in cache when the sparse
      // part is added to it, and a whole number of register tiles (128 rows left a 2-row tile that
      // cost a 6-row one in every block: 126 made the backward pass 1-2.5% faster, V = 642 and 2562)
      constexpr int64_t kBlock = 21 * kMR;
      std::vector<T> direct(static_cast<size_t>(kBlock * fin));
      for (int64_t k = nk - 1; k >= 0; --k) {
        if (k + 1 < nk) {
#pragma omp barrier
        }
        T* ak = buf[k % 2];
        for (int64_t r0 = own.begin; r0 < own.end; r0 += kBlock) {
          const int64_t r1 = std::min(own.end, r0 + kBlock);
          T* out = k + 1 == nk ? ak + r0 * fin : direct.data();
          product_rows(r1 - r0, gy + r0 * fout, fout, fout, static_cast<const T*>(nullptr), 0, wt[k],
                       static_cast<const T*>(nullptr), out);
          if (k + 1 == nk) continue;
          recurrence_rows(lt, nv, fin, T(k >= 1 ? 2 : 1), buf[(k + 1) % 2], fin, ak, fin,
                          static_cast<const T*>(direct.data()), fin, k + 2 < nk ? ak : nullptr, fin, r0, r1);
        }
      }
    }
    if (gw || gb) {
#pragma omp barrier
      // Sum the blocks' partials, each thread over its own slice of the entries.
      if (gw)
        sum_partials(kf * fout, blocks.count, tid, nt, [&](int64_t t, int64_t q) { return partial_w[t].data()[q]; }, gw);
      if (gb) sum_partials(fout, blocks.count, tid, nt, [&](int64_t t, int64_t q) { return partial_b[t][q]; }, gb);
    }
  });
}

#define PYMESHPOSE_INSTANTIATE(T)                                                                                  \
  template void cheb_conv_forward(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&, const Array<T>&, \
                                  const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&);            \
  template void cheb_conv_backward(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&,                 \
                                   const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,            \
                                   const Array<T>&, const Array<T>&, const Array<T>&);
PYMESHPOSE_INSTANTIATE(float)
PYMESHPOSE_INSTANTIATE(double)
#undef PYMESHPOSE_INSTANTIATE

}  // namespace pymeshpose
