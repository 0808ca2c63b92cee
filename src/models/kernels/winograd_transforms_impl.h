// The Winograd tile transforms' code (winograd_transforms.h), included once by each
// winograd_transforms_<level>.cpp, which compiles it with that level's flags and names the
// namespace DEFOM_WINOGRAD_LEVEL. Everything here has internal linkage and calls no library
// template: a function the linker could merge across the three files might run another level's
// instructions.
#ifndef DEFOM_WINOGRAD_LEVEL
#error "define DEFOM_WINOGRAD_LEVEL before including winograd_transforms_impl.h"
#endif

#include <cstdint>

#include "models/kernels/winograd_transforms.h"
#if defined(__SSE2__)
#include <immintrin.h>
#endif

namespace defom::models::winograd::DEFOM_WINOGRAD_LEVEL {
namespace {

inline int64_t lo(int64_t a, int64_t b) { return a < b ? a : b; }
inline int64_t hi(int64_t a, int64_t b) { return a < b ? b : a; }

inline void zero(float* p, int64_t n) {
  for (int64_t i = 0; i < n; ++i) p[i] = 0.f;
}

// kLanes tiles at a time, in GCC's generic vectors: one AVX-512 register, two AVX2 ones or four
// SSE2 ones, whichever this file is compiled for (the streamed stores below need whole 64-byte
// blocks). Passed by reference only: by value, the vector ABI would depend on the level.
typedef float Vec __attribute__((vector_size(kLanes * sizeof(float))));

inline void load(Vec& v, const float* p) { __builtin_memcpy(&v, p, sizeof v); }

// A block of a frequency plane, streamed where it is 64-byte aligned: a non-temporal store, with
// no read of the line before it is overwritten. A wide layer's frequency planes are tens of MB,
// written once and read once by the products, and an ordinary store's read-for-ownership was
// half of the transform's memory traffic (on the AVX-512 host: the 3x3 convolutions of the
// training step 1.1-1.4x faster). The caller fences before the planes are read
// (winograd_conv.cpp).
inline void store_plane(float* p, const Vec& v) {
  if ((reinterpret_cast<uintptr_t>(p) & 63) == 0) {
#if defined(__AVX512F__)
    __m512 r;
    __builtin_memcpy(&r, &v, sizeof r);
    _mm512_stream_ps(p, r);
    return;
#elif defined(__AVX__)
    __m256 r[2];
    __builtin_memcpy(r, &v, sizeof r);
    for (int i = 0; i < 2; ++i) _mm256_stream_ps(p + 8 * i, r[i]);
    return;
#elif defined(__SSE2__)
    __m128 r[4];
    __builtin_memcpy(r, &v, sizeof r);
    for (int i = 0; i < 4; ++i) _mm_stream_ps(p + 4 * i, r[i]);
    return;
#endif
  }
  __builtin_memcpy(p, &v, sizeof v);
}

// The first n < kLanes lanes of a block.
inline void store_lanes(float* p, const Vec& v, int64_t n) {
  float tmp[kLanes];
  __builtin_memcpy(tmp, &v, sizeof tmp);
  for (int64_t j = 0; j < n; ++j) p[j] = tmp[j];
}

// out[k][t] = f(in[0][t], ..., in[NI-1][t])[k] for t < n: one transform step along a row of n
// tiles. Inputs and outputs never overlap (ivdep: vectorised without overlap checks).
template <int NI, int NO, typename F>
inline void map_rows(const float* const (&in)[NI], float* const (&out)[NO], int64_t n, F f) {
#pragma GCC ivdep
  for (int64_t t = 0; t < n; ++t) {
    float v[NI], r[NO];
    for (int i = 0; i < NI; ++i) v[i] = in[i][t];
    f(v, r);
    for (int k = 0; k < NO; ++k) out[k][t] = r[k];
  }
}

// The 1-D transforms, on floats (map_rows) and on blocks of kLanes tiles (T = Vec).
// B^T applied to 6-vectors: out[k] = sum_j BT[k][j] d_j with B^T = [4 0 -5 0 1 0;
// 0 -4 -4 1 1 0; 0 4 -4 -1 1 0; 0 -2 -1 2 1 0; 0 2 -1 -2 1 0; 0 4 0 -5 0 1] (Lavin and Gray's
// F(4x4, 3x3)).
template <typename T>
inline void apply_bt(const T* v, T* o) {
  o[0] = 4.f * v[0] - 5.f * v[2] + v[4];
  o[1] = -4.f * (v[1] + v[2]) + v[3] + v[4];
  o[2] = 4.f * (v[1] - v[2]) - v[3] + v[4];
  o[3] = 2.f * (v[3] - v[1]) - v[2] + v[4];
  o[4] = 2.f * (v[1] - v[3]) - v[2] + v[4];
  o[5] = 4.f * v[1] - 5.f * v[3] + v[5];
}

// A^T = [1 1 1 1 1 0; 0 1 -1 2 -2 0; 0 1 1 4 4 0; 0 1 -1 8 -8 1]: 6 rows in, 4 out.
template <typename T>
inline void apply_at(const T* v, T* o) {
  const T a = v[1] + v[2], b = v[1] - v[2], c = v[3] + v[4], e = v[3] - v[4];
  o[0] = v[0] + a + c;
  o[1] = b + 2.f * e;
  o[2] = a + 4.f * c;
  o[3] = b + 8.f * e + v[5];
}

// A (6x4), the adjoint of A^T: 4 rows in, 6 out.
template <typename T>
inline void apply_a(const T* v, T* o) {
  const T s = v[0] + v[2], d = v[1] + v[3], s4 = v[0] + 4.f * v[2], d8 = 2.f * v[1] + 8.f * v[3];
  o[0] = v[0];
  o[1] = s + d;
  o[2] = s - d;
  o[3] = s4 + d8;
  o[4] = s4 - d8;
  o[5] = v[3];
}

// B (6x6), the adjoint of B^T: o[i] = sum_k B^T[k][i] v[k].
template <typename T>
inline void apply_b(const T* v, T* o) {
  const T a = v[1] + v[2], b = v[2] - v[1], c = v[3] + v[4], e = v[4] - v[3];
  o[0] = 4.f * v[0];
  o[1] = 4.f * (b + v[5]) + 2.f * e;
  o[2] = -5.f * v[0] - 4.f * a - c;
  o[3] = -b - 2.f * e - 5.f * v[5];
  o[4] = v[0] + a + c;
  o[5] = v[5];
}

// Which of the four a tile transform applies.
enum class Op { kBt, kAt, kA, kB };
template <Op op, typename T>
inline void apply1(const T* v, T* o) {
  if constexpr (op == Op::kBt) {
    apply_bt(v, o);
  } else if constexpr (op == Op::kAt) {
    apply_at(v, o);
  } else if constexpr (op == Op::kA) {
    apply_a(v, o);
  } else {
    apply_b(v, o);
  }
}

template <Op op, int NI, int NO>
inline void apply_rows(const float* const (&in)[NI], float* const (&out)[NO], int64_t n) {
  map_rows(in, out, n, [](const float* v, float* o) { apply1<op>(v, o); });
}

// Tile row `ty` of one plane, deinterleaved: row r (image row 4 ty + r - offset) split into
// phases ph[r][q][t] = row[4 t + q - offset] for t < tiles, zero outside the image. The tiles
// whose four taps are all inside the row take a loop of four interleaved loads, which the
// compiler vectorises (a strided gather one float at a time was most of the input transform).
inline void load_phases(const float* plane, const Geometry& g, int64_t ty, int64_t rows,
                        int64_t offset, int64_t tiles, float* buf) {
  const int64_t inner_lo = lo(tiles, (offset + kTile - 1) / kTile);
  const int64_t inner_hi = hi(inner_lo, lo(tiles, (g.W + offset) / kTile));
  for (int64_t r = 0; r < rows; ++r) {
    const int64_t y = kTile * ty + r - offset;
    float* ph = buf + r * kTile * tiles;
    if (y < 0 || y >= g.H) {
      zero(ph, kTile * tiles);
      continue;
    }
    const float* row = plane + y * g.W;
    const auto edge = [&](int64_t t) {
      for (int64_t q = 0; q < kTile; ++q) {
        const int64_t x = kTile * t + q - offset;
        ph[q * tiles + t] = (x >= 0 && x < g.W) ? row[x] : 0.f;
      }
    };
    for (int64_t t = 0; t < inner_lo; ++t) edge(t);
    const float* __restrict src = row - offset;
    float* __restrict p0 = ph;
    float* __restrict p1 = ph + tiles;
    float* __restrict p2 = ph + 2 * tiles;
    float* __restrict p3 = ph + 3 * tiles;
    for (int64_t t = inner_lo; t < inner_hi; ++t) {
      p0[t] = src[kTile * t];
      p1[t] = src[kTile * t + 1];
      p2[t] = src[kTile * t + 2];
      p3[t] = src[kTile * t + 3];
    }
    for (int64_t t = inner_hi; t < tiles; ++t) edge(t);
  }
}

// Along the columns of the NI rows d (each tw tiles) for column k2: `op` into the six planes
// k1 * 6 + k2, each in blocks of kLanes tiles aligned to 64 bytes in the planes (the frequency
// planes' stride fs is a multiple of kLanes), streamed; the head and tail blocks, partial, are
// ordinary stores.
template <int NI, Op op>
inline void stream_column(const float* const (&d)[NI], int64_t tw, float* planes, int64_t k2,
                          int64_t fs) {
  const auto block = [&](int64_t t0, int64_t n) {
    Vec col[NI], out[6];
    for (int r = 0; r < NI; ++r) load(col[r], d[r] + t0);
    apply1<op>(col, out);
    for (int k1 = 0; k1 < kIn; ++k1) {
      float* p = planes + (k1 * kIn + k2) * fs + t0;
      if (n == kLanes) {
        store_plane(p, out[k1]);
      } else {
        store_lanes(p, out[k1], n);
      }
    }
  };
  const int64_t misaligned = static_cast<int64_t>(reinterpret_cast<uintptr_t>(planes) / 4) % kLanes;
  const int64_t head = lo(tw, (kLanes - misaligned) % kLanes);
  if (head > 0) block(0, head);
  int64_t t0 = head;
  for (; t0 + kLanes <= tw; t0 += kLanes) block(t0, kLanes);
  if (t0 < tw) block(t0, tw - t0);
}

// The separable transform of one row of tiles into the 36 frequency planes (planes[f * fs + j]
// for tile j): `op` along each of the NI deinterleaved input rows into `rowt`, then along its
// columns (streamed when asked, the row long enough and fs a multiple of kLanes). Tap i of a
// tile is phase i % 4 at tile t + i / 4 (len: a phase's length).
template <int NI, Op op>
inline void tile_row_to_planes(const float* phases, int64_t len, int64_t tw, float* rowt,
                               float* planes, int64_t fs, bool stream) {
  for (int64_t r = 0; r < NI; ++r) {  // along each row
    const float* ph = phases + r * kTile * len;
    const float* d[NI];
    for (int i = 0; i < NI; ++i) d[i] = ph + (i % kTile) * len + i / kTile;
    float* out[6];
    for (int k = 0; k < 6; ++k) out[k] = rowt + (r * kIn + k) * tw;
    apply_rows<op>(d, out, tw);
  }
  stream = stream && tw >= kLanes && fs % kLanes == 0;
  for (int64_t k2 = 0; k2 < kIn; ++k2) {  // along the columns
    const float* d[NI];
    for (int r = 0; r < NI; ++r) d[r] = rowt + (r * kIn + k2) * tw;
    if (stream) {
      stream_column<NI, op>(d, tw, planes, k2, fs);
    } else {
      float* out[6];
      for (int k1 = 0; k1 < 6; ++k1) out[k1] = planes + (k1 * kIn + k2) * fs;
      apply_rows<op>(d, out, tw);
    }
  }
}

void input_row(const float* plane, const Geometry& g, int64_t ty, float* V, int64_t fs, bool stream,
               float* scratch) {
  // 6-wide tiles at a stride of 4 overlap the next tile: one phase entry more.
  float* phases = scratch;
  float* rowt = scratch + kIn * kTile * (g.tw + 1);
  load_phases(plane, g, ty, kIn, 1, g.tw + 1, phases);
  tile_row_to_planes<kIn, Op::kBt>(phases, g.tw + 1, g.tw, rowt, V, fs, stream);
}

void output_row(const float* M, int64_t fs, const Geometry& g, int64_t ty, float bias, float* plane,
                float* scratch) {
  const int64_t tw = g.tw;
  float* s = scratch;
  float* o = scratch + kIn * kTile * tw;
  for (int64_t k1 = 0; k1 < kIn; ++k1) {  // along the columns of each frequency row
    const float* m[6];
    float* out[4];
    for (int k2 = 0; k2 < 6; ++k2) m[k2] = M + (k1 * kIn + k2) * fs;
    for (int i2 = 0; i2 < 4; ++i2) out[i2] = s + (k1 * kTile + i2) * tw;
    apply_rows<Op::kAt>(m, out, tw);
  }
  for (int64_t i2 = 0; i2 < kTile; ++i2) {  // along the rows
    const float* m[6];
    float* out[4];
    for (int k1 = 0; k1 < 6; ++k1) m[k1] = s + (k1 * kTile + i2) * tw;
    for (int i1 = 0; i1 < 4; ++i1) out[i1] = o + (i1 * kTile + i2) * tw;
    apply_rows<Op::kAt>(m, out, tw);
  }
  const int64_t full = g.W / kTile;
  for (int64_t i1 = 0; i1 < kTile; ++i1) {
    const int64_t yy = kTile * ty + i1;
    if (yy >= g.H) break;
    float* row = plane + yy * g.W;
    const float* o0 = o + (i1 * kTile) * tw;
    // Four interleaved stores per tile (vectorised, as the loads of load_phases).
    float* __restrict dst = row;
    const float* __restrict q0 = o0;
    const float* __restrict q1 = o0 + tw;
    const float* __restrict q2 = o0 + 2 * tw;
    const float* __restrict q3 = o0 + 3 * tw;
    for (int64_t t = 0; t < full; ++t) {
      dst[kTile * t] = q0[t] + bias;
      dst[kTile * t + 1] = q1[t] + bias;
      dst[kTile * t + 2] = q2[t] + bias;
      dst[kTile * t + 3] = q3[t] + bias;
    }
    for (int64_t xx = full * kTile; xx < g.W; ++xx) {
      row[xx] = o0[(xx % kTile) * tw + xx / kTile] + bias;
    }
  }
}

void output_adjoint_row(const float* plane, const Geometry& g, int64_t ty, float* dM, int64_t fs,
                        bool stream, float* scratch) {
  float* phases = scratch;
  float* rowt = scratch + kTile * kTile * g.tw;
  load_phases(plane, g, ty, kTile, 0, g.tw, phases);
  tile_row_to_planes<kTile, Op::kA>(phases, g.tw, g.tw, rowt, dM, fs, stream);
}

// One image row from the six column rows p[i2 * pw + t] of a tile row's tiles: column 4 t + q is
// tile t's column q + 1, plus tile t - 1's column 5 (q = 0) and tile t + 1's column 0 (q = 3);
// written (kAdd false) or added to what the row holds.
template <bool kAdd>
inline void overlap_add_row(const float* p, int64_t pw, const Geometry& g, float* __restrict dst) {
  const float* __restrict q0 = p + pw;
  const float* __restrict q0b = p + 5 * pw - 1;
  const float* __restrict q1 = p + 2 * pw;
  const float* __restrict q2 = p + 3 * pw;
  const float* __restrict q3 = p + 4 * pw;
  const float* __restrict q3b = p + 1;
  const auto put = [](float& d, float v) { d = kAdd ? d + v : v; };
  const int64_t full = g.W / kTile;
  for (int64_t t = 0; t < full; ++t) {
    put(dst[kTile * t], q0[t] + q0b[t]);
    put(dst[kTile * t + 1], q1[t]);
    put(dst[kTile * t + 2], q2[t]);
    put(dst[kTile * t + 3], q3[t] + q3b[t]);
  }
  for (int64_t xx = full * kTile; xx < g.W; ++xx) {
    const int64_t t = xx / kTile, q = xx % kTile;
    float v = p[(q + 1) * pw + t];
    if (q == 0) v += q0b[t];
    if (q == 3) v += q3b[t];
    put(dst[xx], v);
  }
}

// The input transform's adjoint for tile row ty: B dV B^T of each tile, its 6x6 entries added
// where the tiles overlap (rows and columns 4 t - 1 .. 4 t + 4). Rows 4 ty .. 4 ty + 4 are
// written and rows 4 ty - 1 and 4 ty added to (they hold tile row ty - 1's share), so the tile
// rows of a plane run in order (winograd_conv.cpp).
void input_adjoint_row(const float* dV, int64_t fs, const Geometry& g, int64_t ty, float* plane,
                       float* scratch) {
  const int64_t tw = g.tw;
  float* s = scratch;                   // (i1, k2) rows: B along the frequency rows
  float* p = scratch + kFreq * tw + 1;  // (i2) rows of one i1, one slot either side
  const int64_t pw = tw + 2;
  for (int64_t k2 = 0; k2 < kIn; ++k2) {
    const float* m[6];
    float* out[6];
    for (int k1 = 0; k1 < 6; ++k1) m[k1] = dV + (k1 * kIn + k2) * fs;
    for (int i1 = 0; i1 < 6; ++i1) out[i1] = s + (i1 * kIn + k2) * tw;
    apply_rows<Op::kB>(m, out, tw);
  }
  p[5 * pw - 1] = p[tw] = 0.f;  // tile -1's column 5 and tile tw's column 0: outside
  for (int64_t i1 = 0; i1 < kIn; ++i1) {
    const int64_t yy = kTile * ty + i1 - 1;
    if (yy < 0) continue;
    if (yy >= g.H) break;
    const float* m[6];
    float* out[6];
    for (int k2 = 0; k2 < 6; ++k2) m[k2] = s + (i1 * kIn + k2) * tw;
    for (int i2 = 0; i2 < 6; ++i2) out[i2] = p + i2 * pw;
    apply_rows<Op::kB>(m, out, tw);
    float* dst = plane + yy * g.W;
    if (i1 < 2 && ty > 0) {  // rows 4 ty - 1 and 4 ty: tile row ty - 1 wrote its share
      overlap_add_row<true>(p, pw, g, dst);
    } else {
      overlap_add_row<false>(p, pw, g, dst);
    }
  }
}

}  // namespace

const Transforms kTable = {input_row, output_row, output_adjoint_row, input_adjoint_row};

}  // namespace defom::models::winograd::DEFOM_WINOGRAD_LEVEL
