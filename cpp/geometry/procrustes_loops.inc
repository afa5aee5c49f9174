// The float point loops of procrustes.cpp, compiled twice (see there): PYMESHPOSE_TARGET is the
// function attribute of the copy (nothing, or target("avx2,fma")) and PYMESHPOSE_MADD(a, b, c) is
// a * b + c (a product then a sum, or one fused multiply-add: the two copies agree to float
// rounding, not bit for bit). x86-64 only (SSE2 is part of its baseline).

// Four points (12 floats, x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3) to lanes x = (x0..x3), y, z.
PYMESHPOSE_TARGET inline void load_xyz4(const float* p, __m128& x, __m128& y, __m128& z) {
  const __m128 a = _mm_loadu_ps(p), b = _mm_loadu_ps(p + 4), c = _mm_loadu_ps(p + 8);
  x = _mm_shuffle_ps(_mm_shuffle_ps(a, a, _MM_SHUFFLE(3, 3, 0, 0)), _mm_shuffle_ps(b, c, _MM_SHUFFLE(1, 1, 2, 2)),
                     _MM_SHUFFLE(2, 0, 2, 0));
  y = _mm_shuffle_ps(_mm_shuffle_ps(a, b, _MM_SHUFFLE(0, 0, 1, 1)), _mm_shuffle_ps(b, c, _MM_SHUFFLE(2, 2, 3, 3)),
                     _MM_SHUFFLE(2, 0, 2, 0));
  z = _mm_shuffle_ps(_mm_shuffle_ps(a, b, _MM_SHUFFLE(1, 1, 2, 2)), _mm_shuffle_ps(c, c, _MM_SHUFFLE(3, 3, 0, 0)),
                     _MM_SHUFFLE(2, 0, 2, 0));
}

PYMESHPOSE_TARGET inline double lane_sum(__m128 v) {
  alignas(16) float t[4];
  _mm_store_ps(t, v);
  return (static_cast<double>(t[0]) + t[1]) + (static_cast<double>(t[2]) + t[3]);
}

// The forward's sums over the points [0, N - N % 4) of one item, four points a step in float lanes,
// in blocks of kFloatBlock points flushed to double (the arithmetic of accumulate_range); returns the
// number of points done, the caller adds the rest. By hand: the compiler's strided-load code for
// accumulate_range is about twice as slow.
template <bool Weighted>
PYMESHPOSE_TARGET py::ssize_t accumulate_xyz4(const float* s, const float* d, const float* w, py::ssize_t N,
                                              Moments& mo) {
  const __m128 s0 = _mm_set1_ps(s[0]), s1 = _mm_set1_ps(s[1]), s2 = _mm_set1_ps(s[2]);
  const __m128 d0 = _mm_set1_ps(d[0]), d1 = _mm_set1_ps(d[1]), d2 = _mm_set1_ps(d[2]);
  const py::ssize_t n4 = N - N % 4;
  py::ssize_t i = 0;
  while (i < n4) {
    const py::ssize_t stop = i + std::min(kFloatBlock, n4 - i);
    __m128 acc[15], w_sum = _mm_setzero_ps(), w_min = _mm_setzero_ps();
    for (auto& v : acc) v = _mm_setzero_ps();
    for (; i < stop; i += 4) {
      __m128 x0, x1, x2, y0, y1, y2;
      load_xyz4(s + 3 * i, x0, x1, x2);
      load_xyz4(d + 3 * i, y0, y1, y2);
      x0 = _mm_sub_ps(x0, s0), x1 = _mm_sub_ps(x1, s1), x2 = _mm_sub_ps(x2, s2);
      y0 = _mm_sub_ps(y0, d0), y1 = _mm_sub_ps(y1, d1), y2 = _mm_sub_ps(y2, d2);
      if (Weighted) {
        const __m128 wi = _mm_loadu_ps(w + i);
        w_sum = _mm_add_ps(w_sum, wi);
        w_min = _mm_min_ps(w_min, wi);
        y0 = _mm_mul_ps(wi, y0), y1 = _mm_mul_ps(wi, y1), y2 = _mm_mul_ps(wi, y2);
        acc[0] = PYMESHPOSE_MADD(wi, x0, acc[0]);
        acc[1] = PYMESHPOSE_MADD(wi, x1, acc[1]);
        acc[2] = PYMESHPOSE_MADD(wi, x2, acc[2]);
      } else {
        acc[0] = _mm_add_ps(acc[0], x0), acc[1] = _mm_add_ps(acc[1], x1), acc[2] = _mm_add_ps(acc[2], x2);
      }
      acc[3] = _mm_add_ps(acc[3], y0), acc[4] = _mm_add_ps(acc[4], y1), acc[5] = _mm_add_ps(acc[5], y2);
      acc[6] = PYMESHPOSE_MADD(y0, x0, acc[6]);
      acc[7] = PYMESHPOSE_MADD(y0, x1, acc[7]);
      acc[8] = PYMESHPOSE_MADD(y0, x2, acc[8]);
      acc[9] = PYMESHPOSE_MADD(y1, x0, acc[9]);
      acc[10] = PYMESHPOSE_MADD(y1, x1, acc[10]);
      acc[11] = PYMESHPOSE_MADD(y1, x2, acc[11]);
      acc[12] = PYMESHPOSE_MADD(y2, x0, acc[12]);
      acc[13] = PYMESHPOSE_MADD(y2, x1, acc[13]);
      acc[14] = PYMESHPOSE_MADD(y2, x2, acc[14]);
    }
    for (int k = 0; k < 3; ++k) mo.cs[k] += lane_sum(acc[k]), mo.cd[k] += lane_sum(acc[3 + k]);
    for (int k = 0; k < 9; ++k) mo.m[k] += lane_sum(acc[6 + k]);
    if (Weighted) {
      alignas(16) float t[4];
      _mm_store_ps(t, w_min);
      mo.W += lane_sum(w_sum);
      mo.wmin = std::min({mo.wmin, static_cast<double>(t[0]), static_cast<double>(t[1]), static_cast<double>(t[2]),
                          static_cast<double>(t[3])});
    }
  }
  return n4;
}

// The backward's point loop (backward_points without the weights' gradient) over the points
// [0, N - 1) of one item, one point a step: its x_i (y_i) in the lanes of one register, the outputs
// w_i (dL/dM) x_i and w_i (dL/dM)^T y_i as three multiply-adds of gm's columns (rows) with the
// broadcast coordinates. Each load and store reaches one float past its point (written again by the
// next point's store), so the caller does the last point. gm: dL/dM row-major; c: c'_src, c'_dst.
template <bool Weighted, bool GS, bool GD>
PYMESHPOSE_TARGET void backward_xyz(const float* s, const float* d, const float* w, py::ssize_t N, const float* gm,
                                    const float* c, float* gs, float* gd) {
  const __m128 ref_s = _mm_setr_ps(s[0], s[1], s[2], 0.0f), ref_d = _mm_setr_ps(d[0], d[1], d[2], 0.0f);
  const __m128 cs = _mm_setr_ps(c[0], c[1], c[2], 0.0f), cd = _mm_setr_ps(c[3], c[4], c[5], 0.0f);
  const __m128 col0 = _mm_setr_ps(gm[0], gm[3], gm[6], 0.0f), col1 = _mm_setr_ps(gm[1], gm[4], gm[7], 0.0f),
               col2 = _mm_setr_ps(gm[2], gm[5], gm[8], 0.0f);
  const __m128 row0 = _mm_setr_ps(gm[0], gm[1], gm[2], 0.0f), row1 = _mm_setr_ps(gm[3], gm[4], gm[5], 0.0f),
               row2 = _mm_setr_ps(gm[6], gm[7], gm[8], 0.0f);
  for (py::ssize_t i = 0; i + 1 < N; ++i) {
    const __m128 wi = Weighted ? _mm_set1_ps(w[i]) : _mm_setzero_ps();
    if (GD) {
      const __m128 x = _mm_sub_ps(_mm_sub_ps(_mm_loadu_ps(s + 3 * i), ref_s), cs);
      __m128 a = _mm_mul_ps(col0, _mm_shuffle_ps(x, x, _MM_SHUFFLE(0, 0, 0, 0)));
      a = PYMESHPOSE_MADD(col1, _mm_shuffle_ps(x, x, _MM_SHUFFLE(1, 1, 1, 1)), a);
      a = PYMESHPOSE_MADD(col2, _mm_shuffle_ps(x, x, _MM_SHUFFLE(2, 2, 2, 2)), a);
      _mm_storeu_ps(gd + 3 * i, Weighted ? _mm_mul_ps(wi, a) : a);
    }
    if (GS) {
      const __m128 y = _mm_sub_ps(_mm_sub_ps(_mm_loadu_ps(d + 3 * i), ref_d), cd);
      __m128 a = _mm_mul_ps(row0, _mm_shuffle_ps(y, y, _MM_SHUFFLE(0, 0, 0, 0)));
      a = PYMESHPOSE_MADD(row1, _mm_shuffle_ps(y, y, _MM_SHUFFLE(1, 1, 1, 1)), a);
      a = PYMESHPOSE_MADD(row2, _mm_shuffle_ps(y, y, _MM_SHUFFLE(2, 2, 2, 2)), a);
      _mm_storeu_ps(gs + 3 * i, Weighted ? _mm_mul_ps(wi, a) : a);
    }
  }
}
