// Dense products for the float kernels: C = [A | A2] B (+ bias) and C += [A | A2]^T B, row-major.
// Eigen's GEMM only has SSE2 in the portable build. On a CPU with AVX2 and FMA (common/simd.hpp), the
// float products instead run a 6x16 register-blocked micro-kernel compiled for that target only, over
// B packed in panels of 16 columns; no Eigen template is instantiated with those flags, so nothing is
// shared between the two paths. double, and other CPUs, use Eigen. Two operands A and A2 let a caller
// multiply a concatenation [A | A2] without copying it (the Chebyshev convolution's [x | Z]).
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <vector>

#include "common/array.hpp"
#include "common/simd.hpp"

namespace pymeshpose {
namespace gemm {


constexpr int kMR = 6;   // rows of a register tile
constexpr int kNR = 16;  // columns of a register tile (two 8-float AVX registers)
// Rows of a chunk of add_transposed_product's sum over rows: a strip of A (kSumChunk x 6) and a panel of B
// (kSumChunk x 16) stay in L1. RowBlocks makes its blocks whole chunks.
constexpr int64_t kSumChunk = 128;

#if PYMESHPOSE_X86_SIMD
// An operand A of a product, A(i, p) = a[i * is + p * ps] for p < k: the left factor (rows i, inner
// index p) of a register tile, or one block of inner indices of it (Seg{} is the empty block).
struct Seg {
  const float* a = nullptr;
  int64_t k = 0, is = 0, ps = 0;
};

// C[0..mr, 0..nr) = (accumulate ? C : 0) + sum_p [A | A2](i, p) Bp[p][0..16) + bias[0..16), where the
// inner index p runs over the s.k columns of A = s, then the s2.k columns of A2 = s2 (e.g. T_0 from x,
// then T_1 .. T_{K-1} from Z), and Bp is a packed panel (s.k + s2.k rows of 16 floats, zero-padded).
// Rows past mr read row mr - 1 again (always valid memory); their results are dropped.
// Wide = false computes the first 8 columns only (nr <= 8: the last panel of a product whose width is
// not a multiple of 16, e.g. 18 = 16 + 2, would otherwise cost a whole 16-wide panel).
template <bool Wide>
__attribute__((target("avx2,fma"), always_inline)) inline void tile_6x16(Seg s, Seg s2, const float* bp, float* c, int64_t ldc, int mr,
                                                    int nr, bool accumulate, const float* bias) {
  __m256 c00 = _mm256_setzero_ps(), c01 = _mm256_setzero_ps(), c10 = _mm256_setzero_ps(),
         c11 = _mm256_setzero_ps(), c20 = _mm256_setzero_ps(), c21 = _mm256_setzero_ps(),
         c30 = _mm256_setzero_ps(), c31 = _mm256_setzero_ps(), c40 = _mm256_setzero_ps(),
         c41 = _mm256_setzero_ps(), c50 = _mm256_setzero_ps(), c51 = _mm256_setzero_ps();
  for (const Seg& g : {s, s2}) {
    if (g.k == 0) continue;
    const float* r0 = g.a;
    const float* r1 = g.a + std::min(1, mr - 1) * g.is;
    const float* r2 = g.a + std::min(2, mr - 1) * g.is;
    const float* r3 = g.a + std::min(3, mr - 1) * g.is;
    const float* r4 = g.a + std::min(4, mr - 1) * g.is;
    const float* r5 = g.a + std::min(5, mr - 1) * g.is;
    const int64_t kk = g.k, aps = g.ps;
    for (int64_t p = 0, o = 0; p < kk; ++p, o += aps, bp += kNR) {
      const __m256 b0 = _mm256_loadu_ps(bp), b1 = Wide ? _mm256_loadu_ps(bp + 8) : b0;
#define PYMESHPOSE_TILE_ROW(r, lo, hi)                     \
  {                                                        \
    const __m256 v = _mm256_broadcast_ss(r + o);           \
    lo = _mm256_fmadd_ps(v, b0, lo);                       \
    if constexpr (Wide) hi = _mm256_fmadd_ps(v, b1, hi);   \
  }
      PYMESHPOSE_TILE_ROW(r0, c00, c01) PYMESHPOSE_TILE_ROW(r1, c10, c11) PYMESHPOSE_TILE_ROW(r2, c20, c21)
      PYMESHPOSE_TILE_ROW(r3, c30, c31) PYMESHPOSE_TILE_ROW(r4, c40, c41) PYMESHPOSE_TILE_ROW(r5, c50, c51)
#undef PYMESHPOSE_TILE_ROW
    }
  }
  if (bias) {
    const __m256 b0 = _mm256_loadu_ps(bias), b1 = _mm256_loadu_ps(bias + 8);  // bias_packed: whole panels
    c00 = _mm256_add_ps(c00, b0), c01 = _mm256_add_ps(c01, b1), c10 = _mm256_add_ps(c10, b0);
    c11 = _mm256_add_ps(c11, b1), c20 = _mm256_add_ps(c20, b0), c21 = _mm256_add_ps(c21, b1);
    c30 = _mm256_add_ps(c30, b0), c31 = _mm256_add_ps(c31, b1), c40 = _mm256_add_ps(c40, b0);
    c41 = _mm256_add_ps(c41, b1), c50 = _mm256_add_ps(c50, b0), c51 = _mm256_add_ps(c51, b1);
  }
  if (Wide && mr == kMR && nr == kNR) {
    float* d = c;
    if (accumulate) {
#define PYMESHPOSE_STORE_ROW(lo, hi)                                          \
  _mm256_storeu_ps(d, _mm256_add_ps(lo, _mm256_loadu_ps(d)));                 \
  _mm256_storeu_ps(d + 8, _mm256_add_ps(hi, _mm256_loadu_ps(d + 8)));         \
  d += ldc;
      PYMESHPOSE_STORE_ROW(c00, c01) PYMESHPOSE_STORE_ROW(c10, c11) PYMESHPOSE_STORE_ROW(c20, c21)
      PYMESHPOSE_STORE_ROW(c30, c31) PYMESHPOSE_STORE_ROW(c40, c41) PYMESHPOSE_STORE_ROW(c50, c51)
#undef PYMESHPOSE_STORE_ROW
    } else {
#define PYMESHPOSE_STORE_ROW(lo, hi) \
  _mm256_storeu_ps(d, lo);           \
  _mm256_storeu_ps(d + 8, hi);       \
  d += ldc;
      PYMESHPOSE_STORE_ROW(c00, c01) PYMESHPOSE_STORE_ROW(c10, c11) PYMESHPOSE_STORE_ROW(c20, c21)
      PYMESHPOSE_STORE_ROW(c30, c31) PYMESHPOSE_STORE_ROW(c40, c41) PYMESHPOSE_STORE_ROW(c50, c51)
#undef PYMESHPOSE_STORE_ROW
    }
    return;
  }
  alignas(32) float tile[kMR][kNR];
  _mm256_store_ps(tile[0], c00), _mm256_store_ps(tile[0] + 8, c01), _mm256_store_ps(tile[1], c10);
  _mm256_store_ps(tile[1] + 8, c11), _mm256_store_ps(tile[2], c20), _mm256_store_ps(tile[2] + 8, c21);
  _mm256_store_ps(tile[3], c30), _mm256_store_ps(tile[3] + 8, c31), _mm256_store_ps(tile[4], c40);
  _mm256_store_ps(tile[4] + 8, c41), _mm256_store_ps(tile[5], c50), _mm256_store_ps(tile[5] + 8, c51);
  for (int i = 0; i < mr; ++i)
    for (int j = 0; j < nr; ++j) c[i * ldc + j] = (accumulate ? c[i * ldc + j] : 0.0f) + tile[i][j];
}

// Tiles down the m rows of one panel of C: rows [i, i + kMR) read A from s.a + i * s.is (and s2), the
// last tile fewer rows. One call a panel and row block, with tile_6x16 inlined: its operands stay in
// registers (a call a tile passed two Segs through the stack, ~3% of a forward + backward at V = 642).
template <bool Wide>
__attribute__((target("avx2,fma"))) void tile_rows(Seg s, Seg s2, int64_t m, const float* bp, float* c,
                                                    int64_t ldc, int nr, bool accumulate, const float* bias) {
  for (int64_t i = 0; i < m; i += kMR) {
    const Seg t{s.a + i * s.is, s.k, s.is, s.ps};
    const Seg t2 = s2.k ? Seg{s2.a + i * s2.is, s2.k, s2.is, s2.ps} : Seg{};
    tile_6x16<Wide>(t, t2, bp, c + i * ldc, ldc, static_cast<int>(std::min<int64_t>(kMR, m - i)), nr, accumulate,
                    bias);
  }
}

// Tiles along the n columns of C for one strip of mr rows (s): panel q is packed at bp + q * panel_size
// and written to c + q * kNR; the last panel, of at most 8 columns, in tile_6x16's narrow form.
__attribute__((target("avx2,fma"))) inline void tile_panels(Seg s, int64_t n, const float* bp, int64_t panel_size,
                                                      float* c, int64_t ldc, int mr, bool accumulate) {
  for (int64_t q = 0, j = 0; j < n; ++q, j += kNR) {
    const int nr = static_cast<int>(std::min<int64_t>(kNR, n - j));
    if (nr > 8)
      tile_6x16<true>(s, Seg{}, bp + q * panel_size, c + j, ldc, mr, nr, accumulate, nullptr);
    else
      tile_6x16<false>(s, Seg{}, bp + q * panel_size, c + j, ldc, mr, nr, accumulate, nullptr);
  }
}
#endif

// Writes B (kk x n), given by get(p, j), as panels of kNR columns: out[(j / kNR) * kk * kNR + p * kNR +
// j % kNR], zero past n.
template <typename T, typename Get>
void pack_panels(int64_t kk, int64_t n, Get get, T* out) {
  const int64_t panels = (n + kNR - 1) / kNR;
  for (int64_t q = 0; q < panels; ++q)
    for (int64_t p = 0; p < kk; ++p)
      for (int j = 0; j < kNR; ++j) {
        const int64_t col = q * kNR + j;
        out[(q * kk + p) * kNR + j] = col < n ? get(p, col) : T(0);
      }
}

// pack_panels for a row-major B (row p at src + p * ld): whole rows of a panel are block copies (the
// element-wise loop cost ~2% of a forward + backward at V = 642).
template <typename T>
void pack_panels_rows(int64_t kk, int64_t n, const T* src, int64_t ld, T* out) {
  const int64_t panels = (n + kNR - 1) / kNR;
  for (int64_t q = 0; q < panels; ++q) {
    const int64_t c0 = q * kNR, width = std::min<int64_t>(kNR, n - c0);
    for (int64_t p = 0; p < kk; ++p) {
      T* o = out + (q * kk + p) * kNR;
      if (width == kNR) {
        std::memcpy(o, src + p * ld + c0, sizeof(T) * kNR);  // a constant size: inlined, no libc call
      } else {
        std::copy_n(src + p * ld + c0, width, o);
        std::fill(o + width, o + kNR, T(0));
      }
    }
  }
}

// The right-hand side B (kk x n) of C = A B: row-major for Eigen, and packed for the SIMD kernel.
template <typename T>
struct Rhs {
  int64_t kk = 0, n = 0;
  bool simd = false;
  RowMatrix<T> dense;
  std::vector<T> packed;
  std::vector<T> bias_packed;  // (panels * kNR,), empty without a bias
  template <typename Get>
  Rhs(int64_t kk_, int64_t n_, Get get, const T* bias) : kk(kk_), n(n_), dense(kk_, n_) {
    for (int64_t p = 0; p < kk; ++p)
      for (int64_t j = 0; j < n; ++j) dense(p, j) = get(p, j);
    simd = use_simd<T>();
    if (simd) {
      const int64_t panels = (n + kNR - 1) / kNR;
      packed.resize(static_cast<size_t>(panels * kk * kNR));
      pack_panels<T>(kk, n, get, packed.data());
      if (bias) {
        bias_packed.assign(static_cast<size_t>(panels * kNR), T(0));
        std::copy(bias, bias + n, bias_packed.begin());
      }
    }
  }
};

template <typename T>
using StridedMap = Eigen::Map<const RowMatrix<T>, 0, Eigen::OuterStride<>>;

// C (m x n) = [A | A2] B (+ bias), C row-major and contiguous: A (m x k) and A2 (m x (B.kk - k)) are
// row-major with row strides lda and lda2 (A2 is unused when k == B.kk). Two operands let the forward
// pass take T_0 from x itself rather than from a copy of it in Z.
template <typename T>
void product_rows(int64_t m, const T* a, int64_t k, int64_t lda, const T* a2, int64_t lda2, const Rhs<T>& b,
                  const T* bias, T* c) {
  const int64_t kk = b.kk, n = b.n, k2 = kk - k;
#if PYMESHPOSE_X86_SIMD
  if constexpr (std::is_same<T, float>::value) {
    if (b.simd) {
      // A block of kMC rows of A stays in L2 while each packed panel of B (in L1) sweeps over it.
      constexpr int64_t kMC = 16 * kMR;
      const int64_t panels = (n + kNR - 1) / kNR;
      for (int64_t i0 = 0; i0 < m; i0 += kMC) {
        const int64_t i1 = std::min(m, i0 + kMC);
        for (int64_t q = 0; q < panels; ++q) {
          const int nr = static_cast<int>(std::min<int64_t>(kNR, n - q * kNR));
          const Seg s{a + i0 * lda, k, lda, 1}, s2 = k2 ? Seg{a2 + i0 * lda2, k2, lda2, 1} : Seg{};
          const float* bq = b.packed.data() + q * kk * kNR;
          const float* biasq = bias ? b.bias_packed.data() + q * kNR : nullptr;
          float* cq = c + i0 * n + q * kNR;
          if (nr > 8)
            tile_rows<true>(s, s2, i1 - i0, bq, cq, n, nr, false, biasq);
          else
            tile_rows<false>(s, s2, i1 - i0, bq, cq, n, nr, false, biasq);
        }
      }
      return;
    }
  }
#endif
  MapMatrix<T> cm(c, m, n);
  cm.noalias() = StridedMap<T>(a, m, k, Eigen::OuterStride<>(lda)) * b.dense.topRows(k);
  if (k2) cm.noalias() += StridedMap<T>(a2, m, k2, Eigen::OuterStride<>(lda2)) * b.dense.bottomRows(k2);
  if (bias) cm.rowwise() += Eigen::Map<const Eigen::Matrix<T, 1, Eigen::Dynamic>>(bias, n);
}

// C ((k + k2) x n) += [A | A2]^T B for A (m x k) and A2 (m x k2), row-major with row strides lda and
// lda2, and B (m x n) row-major and contiguous; `pack` is scratch the SIMD path reuses across calls.
template <typename T>
void add_transposed_product(const T* a, int64_t k, int64_t lda, const T* a2, int64_t k2, int64_t lda2, const T* b,
                            int64_t m, int64_t n, T* c, std::vector<T>& pack) {
#if PYMESHPOSE_X86_SIMD
  if constexpr (std::is_same<T, float>::value) {
    if (use_simd<T>()) {
      const int64_t panels = (n + kNR - 1) / kNR, kd = k + k2;
      pack.resize(static_cast<size_t>(panels * kSumChunk * kNR + kSumChunk * kMR));
      float* gather = pack.data() + panels * kSumChunk * kNR;  // a strip that straddles A and A2
      for (int64_t m0 = 0; m0 < m; m0 += kSumChunk) {
        const int64_t mc = std::min(kSumChunk, m - m0);
        pack_panels_rows<T>(mc, n, b + m0 * n, n, pack.data());
        for (int64_t i = 0; i < kd; i += kMR) {
          const int mr = static_cast<int>(std::min<int64_t>(kMR, kd - i));
          Seg s;
          if (i + mr <= k) {
            s = {a + m0 * lda + i, mc, 1, lda};
          } else if (i >= k) {
            s = {a2 + m0 * lda2 + (i - k), mc, 1, lda2};
          } else {
            for (int64_t p = 0; p < mc; ++p)
              for (int j = 0; j < mr; ++j)
                gather[p * kMR + j] = i + j < k ? a[(m0 + p) * lda + i + j] : a2[(m0 + p) * lda2 + (i + j - k)];
            s = {gather, mc, 1, kMR};
          }
          tile_panels(s, n, pack.data(), mc * kNR, c + i * n, n, mr, true);
        }
      }
      return;
    }
  }
#endif
  ConstMapMatrix<T> bm(b, m, n);
  MapMatrix<T>(c, k, n).noalias() += StridedMap<T>(a, m, k, Eigen::OuterStride<>(lda)).transpose() * bm;
  if (k2)
    MapMatrix<T>(c + k * n, k2, n).noalias() +=
        StridedMap<T>(a2, m, k2, Eigen::OuterStride<>(lda2)).transpose() * bm;
}

}  // namespace gemm
}  // namespace pymeshpose
