// CPU compositing of projected 2D Gaussians: forward and backward.
//
// Front-to-back alpha compositing over 16x16-pixel tiles, parallel over tiles
// with at::parallel_for (torch's OpenMP pool). Each tile's list of Gaussians
// is in depth order (built by t2m/mapping/rasterizer/binning.py). Per pixel:
//   sigma = 1/2 d^T conic d, d = pixel - mean2d       (pixel centres at integer coordinates)
//   alpha = min(alpha_max, opacity * exp(-sigma)); skipped when sigma < 0 or alpha < alpha_min
//   stop (without this Gaussian) once T * (1 - alpha) < t_min
//   C += f * alpha * T; T *= 1 - alpha
// The forward writes what render returns: rgb = C_rgb + T_final bg, alpha =
// 1 - T_final, the alpha-weighted depth sum D = C_depth and the depth D / alpha
// (0 where alpha < depth_alpha_min); and keeps the final transmittance and the
// number of list entries up to the last contributor per pixel. The backward
// takes the gradients of those four images (any may be absent), turns them into
// dL/dC and dL/dT_final per pixel as it loads the tile, and walks each tile's list back
// from the largest of those, recovering T_i = T_{i+1} / (1 - alpha_i). Per pixel it
// carries one running sum, R = dL/dT_final T_final + sum_f dL/dC_f (colour behind),
// so dL/dalpha_i = (dL/dC . f_i) T_i - R / (1 - alpha_i); per Gaussian it sums
// dL/dsigma weighted by 1, ly and ly^2 per column (ly the row's offset from the tile
// centre), from which the moments that give the mean and conic gradients follow.
//
// The forward's inner loops run over the 16 pixels of a tile row so the compiler
// vectorises them (AVX2/AVX-512 with -march=native); the backward's per-pair loop is
// written with 32-byte vectors, a vector of lanes at a time over the rows, so that its
// per-lane sums stay in registers. Only the rows where the Gaussian's alpha_min ellipse
// meets the tile are visited (struct Reach).
//
// The interface is a plain C ABI called through ctypes, so the build needs only
// <ATen/Parallel.h> (a few seconds) instead of <torch/extension.h> (about 30 s).
// It also holds the counting-sort tile binning used with this backend.
// Every argument is checked in Python before the call.

#include <ATen/Parallel.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <exception>
#include <numeric>
#include <utility>
#include <vector>

namespace {

constexpr int TILE = 16;             // tile side, pixels (binning.TILE_SIZE)
constexpr int TILE_PX = TILE * TILE;
constexpr int NF = 4;                // features per Gaussian: R, G, B, camera depth
constexpr int ND = 2 + 3 + 1 + NF;   // gradient slots: mean2d, conic, opacity, features
static_assert(NF == 4, "backward_tile lists the feature gradient slots one by one");
// 2: csrc/project.cpp linked in; 3: the binning sorts by depth itself; 4: compositing writes and
// takes the gradients of rgb, depth, alpha and the depth sum (background and depth normalisation inside);
// 5: colours and depths as two arrays, the backward sums its per-thread scratch into one array per input;
// 6: an optional pixel mask (pixels outside it are not composited)
constexpr int ABI_VERSION = 6;

// exp(-s) for s >= 0 (clamped to [0, 87]); Cephes expf range reduction and a
// short polynomial, within 3 ulp (1.8e-7 relative), branch-free so that it vectorises.
inline float exp_neg(float s) {
  const float x = -std::min(std::max(s, 0.0f), 87.0f);
  const float n = std::floor(x * 1.44269504088896341f + 0.5f);
  float r = std::fma(n, -0.693359375f, x);
  r = std::fma(n, 2.12194440e-4f, r);
  // exp(r) = 1 + r + r^2 p(r), p of degree 3 fitted for the relative error on |r| <= ln2/2
  // (1.2e-7 before rounding), by Estrin's scheme: two levels
  const float r2 = r * r;
  const float p = std::fma(r2, std::fma(8.3338379503e-3f, r, 4.1898577938e-2f),
                           std::fma(1.6666886383e-1f, r, 4.9999142573e-01f));
  const float y = std::fma(p, r2, r) + 1.0f;
  const float scale = std::bit_cast<float>((static_cast<int32_t>(n) + 127) << 23);
  return y * scale;
}

inline double exp_neg(double s) { return std::exp(-std::max(s, 0.0)); }

// 32-byte vectors (GCC/Clang vector extensions) for the backward's per-pair loop, written out by hand
// so that its seven per-lane sums stay in registers over the rows (the auto-vectorised loop over a
// row's 16 pixels loads and stores them on every row).
template <typename S> struct VecOf { typedef S type __attribute__((vector_size(32))); };
template <typename S> using Vec = typename VecOf<S>::type;
template <typename S> struct IntOf;  // the integer vector of Vec<S>'s lane count and width
template <> struct IntOf<float> { typedef int32_t type __attribute__((vector_size(32))); };
template <> struct IntOf<double> { typedef int64_t type __attribute__((vector_size(32))); };
template <typename S> using IVec = typename IntOf<S>::type;
template <typename S> constexpr int VLANES = 32 / sizeof(S);

template <typename T> inline T load_vec(const void* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}
template <typename T> inline void store_vec(void* p, const T& v) { std::memcpy(p, &v, sizeof(T)); }

// exp_neg of every lane, by the scalar function (the loop vectorises: the same operations, the same bits).
inline Vec<float> exp_neg_vec(Vec<float> s) {
  float in[VLANES<float>], out[VLANES<float>];
  std::memcpy(in, &s, sizeof(s));
#pragma omp simd
  for (int l = 0; l < VLANES<float>; ++l) out[l] = exp_neg(in[l]);
  return load_vec<Vec<float>>(out);
}

inline Vec<double> exp_neg_vec(Vec<double> s) {
  for (int l = 0; l < VLANES<double>; ++l) s[l] = exp_neg(s[l]);
  return s;
}

template <typename S>
struct Scene {
  const S* means2d;     // (N, 2) pixels
  const S* conics;      // (N, 3) a, b, c of the inverse 2D covariance
  const S* opacity;     // (N,)
  const S* colors;      // (N, 3) RGB
  const S* depths;      // (N,) camera depth, the 4th feature
  const int32_t* offsets;  // (tiles + 1,) start of each tile's list in ids
  const int32_t* ids;      // (pairs,) Gaussian index, depth order within a tile
  int64_t n;
  int width, height, tiles_x, tiles_y;
  S alpha_min, alpha_max, t_min;
  S depth_alpha_min;  // depth = D / alpha where alpha >= this, else 0
  S bg[3];            // background colour (0 when none)
  const uint8_t* pixel_mask;  // (H, W), nonzero = composite this pixel; null = every pixel
};

// What the forward writes and the backward reads, (H, W) images unless said.
template <typename S>
struct Images {
  S* rgb;           // (H, W, 3)
  S* depth;
  S* alpha;
  S* depth_sum;
  S* t_final;
  int32_t* last;    // list entries up to the last contributor
};

// The gradients of rgb (H, W, 3), depth, alpha and depth_sum; null = zero.
template <typename S>
struct ImageGrads {
  const S* rgb;
  const S* depth;
  const S* alpha;
  const S* depth_sum;
};

// The tile-independent part of a Gaussian's reach (see Reach), computed once per
// Gaussian before the tiles: q, the ellipse's half extents and its top point.
template <typename S>
struct Shape {
  S q = 0, det = 0, rx = 0, ry = 0, inv_c = 0, top = 0, pad = 0, pad_y = 0;
  bool ok = false;

  Shape() = default;
  Shape(const Scene<S>& sc, S a, S b, S c, S o) {
    q = S(2) * std::log(o / sc.alpha_min);
    det = a * c - b * b;
    if (!(q > 0) || !(det > 0) || !(a > 0) || !(c > 0)) return;
    ok = true;
    rx = std::sqrt(q * c / det);
    ry = std::sqrt(q * a / det);
    pad = S(1e-3) * (S(1) + rx);
    inv_c = S(1) / c;
    top = b * ry / a;
    pad_y = S(1e-3) * (S(1) + ry);
  }
};

template <typename S>
std::vector<Shape<S>> shapes(const Scene<S>& sc) {
  std::vector<Shape<S>> out(sc.n);
  at::parallel_for(0, sc.n, 4096, [&](int64_t begin, int64_t end) {
    for (int64_t g = begin; g < end; ++g)
      out[g] = Shape<S>(sc, sc.conics[3 * g], sc.conics[3 * g + 1], sc.conics[3 * g + 2], sc.opacity[g]);
  });
  return out;
}

// The tile rows [r0, r1] that Gaussian g can reach with alpha >= alpha_min,
// i.e. where its ellipse E = {d : d^T conic d <= q}, q = 2 ln(opacity / alpha_min),
// meets the tile's column strip [x_lo, x_hi]. E ∩ strip is convex, so the rows
// it spans form one interval, and every row in it has a reachable column.
// On the column at offset dx, E spans dy in (-b dx ± sqrt(c q - det dx^2)) / c;
// the upper end is concave in dx with its maximum at E's top point
// dx = -b ry / a (ry = sqrt(q a / det)), so the highest row of E ∩ strip is
// the upper end at that point clamped into the strip (likewise the lowest).
// The bounds are widened a little so that rounding never drops a row that the
// per-pixel test would keep.
template <typename S>
struct Reach {
  int r0 = 0, r1 = -1;  // inclusive; r0 > r1 when nothing is reached

  Reach() = default;
  Reach(const Shape<S>& sh, S u, S v, S b, S c, int x0, int y0, int ncols, int nrows) {
    if (!sh.ok) return;
    const S X0 = std::max(S(x0) - u, -sh.rx), X1 = std::min(S(x0 + ncols - 1) - u, sh.rx);
    if (X0 > X1 + sh.pad) return;
    const S dx_hi = std::clamp(-sh.top, X0, std::max(X0, X1));
    const S dx_lo = std::clamp(sh.top, X0, std::max(X0, X1));
    const S y_hi = (-b * dx_hi + std::sqrt(std::max(c * sh.q - sh.det * dx_hi * dx_hi, S(0)))) * sh.inv_c;
    const S y_lo = (-b * dx_lo - std::sqrt(std::max(c * sh.q - sh.det * dx_lo * dx_lo, S(0)))) * sh.inv_c;
    const S lo = std::clamp(v + y_lo - sh.pad_y - S(y0), S(-1), S(TILE + 1));
    const S hi = std::clamp(v + y_hi + sh.pad_y - S(y0), S(-1), S(TILE + 1));
    r0 = std::max(0, static_cast<int>(std::ceil(lo)));
    r1 = std::min(nrows - 1, static_cast<int>(std::floor(hi)));
  }
};

// A (Gaussian, tile) pair: the Gaussian's 2D parameters and the rows it reaches.
template <typename S>
struct Pair {
  int64_t g = 0;
  S u = 0, v = 0, a = 0, b = 0, c = 0, o = 0;
  Reach<S> reach;

  Pair() = default;
  Pair(const Scene<S>& sc, const Shape<S>* sh, int64_t g_, int x0, int y0, int ncols, int nrows)
      : g(g_), u(sc.means2d[2 * g_]), v(sc.means2d[2 * g_ + 1]), a(sc.conics[3 * g_]),
        b(sc.conics[3 * g_ + 1]), c(sc.conics[3 * g_ + 2]), o(sc.opacity[g_]),
        reach(sh[g_], u, v, b, c, x0, y0, ncols, nrows) {}
};

// Runs fn(tile, chunk) for every tile. Tiles are sorted heaviest first (their
// costs differ by orders of magnitude) and dealt round-robin to n_chunks
// workers: chunk c takes sorted tiles c, c + n_chunks, ... in that order. The
// schedule is static on purpose: each chunk accumulates gradients into its own
// scratch in a fixed order, so the backward is bitwise reproducible for a given
// thread count (a dynamic work queue makes runs differ in the last bits, which
// the mapper's optimisation amplifies; resumed runs must equal uninterrupted ones).
template <typename S, typename Fn, typename Start>
void for_each_tile(const Scene<S>& sc, int n_chunks, Fn&& fn, Start&& start) {
  const int n_tiles = sc.tiles_x * sc.tiles_y;
  std::vector<int32_t> order(n_tiles);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int32_t p, int32_t q) {
    return sc.offsets[p + 1] - sc.offsets[p] > sc.offsets[q + 1] - sc.offsets[q];
  });
  at::parallel_for(0, n_chunks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t chunk = begin; chunk < end; ++chunk) {
      start(static_cast<int>(chunk));
      for (int i = static_cast<int>(chunk); i < n_tiles; i += n_chunks) {
        fn(order[i], static_cast<int>(chunk));
      }
    }
  });
}

template <typename S>
void forward_tile(const Scene<S>& sc, const Shape<S>* sh, int tile, const Images<S>& im) {
  const int x0 = (tile % sc.tiles_x) * TILE, y0 = (tile / sc.tiles_x) * TILE;
  const int nrows = std::min(TILE, sc.height - y0), ncols = std::min(TILE, sc.width - x0);
  alignas(64) S T[TILE_PX];
  alignas(64) S C[NF][TILE_PX];
  alignas(64) int32_t last[TILE_PX];
  alignas(64) int32_t done[TILE_PX];
  bool row_live[TILE];
  for (int p = 0; p < TILE_PX; ++p) {
    T[p] = S(1);
    last[p] = 0;
    done[p] = (p % TILE) >= ncols;  // columns past the image edge
    for (int f = 0; f < NF; ++f) C[f][p] = S(0);
  }
  // Pixels outside the mask start done: they keep T = 1, C = 0 (background, alpha 0, depth 0) and
  // last = 0, so the backward skips them too; a row (a tile) without a masked-in pixel is never visited.
  int rows_live = 0;
  for (int r = 0; r < TILE; ++r) {
    bool any = false;
    if (r < nrows && sc.pixel_mask) {
      const uint8_t* mr = sc.pixel_mask + static_cast<int64_t>(y0 + r) * sc.width + x0;
      for (int l = 0; l < ncols; ++l) {
        done[r * TILE + l] = mr[l] == 0;
        any |= mr[l] != 0;
      }
    } else {
      any = r < nrows;
    }
    row_live[r] = any;
    rows_live += any;
  }

  const int start = sc.offsets[tile], end = sc.offsets[tile + 1];
  // The next pair's loads and rows (a chain of a log, square roots and divisions)
  // are computed before this pair's pixels, so that the core overlaps the two.
  Pair<S> next = start < end ? Pair<S>(sc, sh, sc.ids[start], x0, y0, ncols, nrows) : Pair<S>();
  for (int j = start; j < end && rows_live > 0; ++j) {
    const Pair<S> cur = next;
    if (j + 1 < end) next = Pair<S>(sc, sh, sc.ids[j + 1], x0, y0, ncols, nrows);
    const int64_t g = cur.g;
    const S u = cur.u, v = cur.v, a = cur.a, b = cur.b, c = cur.c, o = cur.o;
    const Reach<S>& reach = cur.reach;
    if (reach.r0 > reach.r1) continue;
    const S f_g[NF] = {sc.colors[3 * g], sc.colors[3 * g + 1], sc.colors[3 * g + 2], sc.depths[g]};
    const int32_t count = j - start + 1;
    const S ha = S(0.5) * a;
    for (int r = reach.r0; r <= reach.r1; ++r) {
      if (!row_live[r]) continue;
      const S dy = S(y0 + r) - v;
      const S hb = b * dy, hc = S(0.5) * c * dy * dy;
      S* Tr = T + r * TILE;
      int32_t* lr = last + r * TILE;
      int32_t* dr = done + r * TILE;
      alignas(64) S w[TILE];
#pragma omp simd
      for (int l = 0; l < TILE; ++l) {
        // Every store below is unconditional (selects act on factors, not on
        // the stored value), so GCC emits no masked stores: a masked store
        // cannot forward to the next Gaussian's load of the same row.
        const S dx = S(x0 + l) - u;
        const S sig = (ha * dx + hb) * dx + hc;
        const S al = std::min(sc.alpha_max, o * exp_neg(sig));
        const bool ok = (sig >= S(0)) & (al >= sc.alpha_min) & (dr[l] == 0);
        const S tn = Tr[l] * (S(1) - al);
        const bool term = ok & (tn < sc.t_min);
        const bool use = ok & !term;
        w[l] = (use ? al : S(0)) * Tr[l];
        Tr[l] *= use ? S(1) - al : S(1);         // = tn exactly where used
        lr[l] = use ? count : lr[l];
        dr[l] |= static_cast<int32_t>(term);
      }
      for (int f = 0; f < NF; ++f) {
        const S fv = f_g[f];
        S* Cr = C[f] + r * TILE;
#pragma omp simd
        for (int l = 0; l < TILE; ++l) Cr[l] += w[l] * fv;
      }
      if (((j - start) & 3) == 3) {  // every 4th entry: has the row finished?
        int alive = 0;
#pragma omp simd reduction(+ : alive)
        for (int l = 0; l < TILE; ++l) alive += dr[l] == 0;
        if (alive == 0) {
          row_live[r] = false;
          --rows_live;
        }
      }
    }
  }
  for (int r = 0; r < nrows; ++r) {
    for (int l = 0; l < ncols; ++l) {
      const int p = r * TILE + l;
      const int64_t q = static_cast<int64_t>(y0 + r) * sc.width + (x0 + l);
      const S t = T[p], al = S(1) - t, d = C[NF - 1][p];
      for (int f = 0; f < 3; ++f) im.rgb[q * 3 + f] = C[f][p] + t * sc.bg[f];
      im.alpha[q] = al;
      im.depth_sum[q] = d;
      im.depth[q] = al >= sc.depth_alpha_min ? d / std::max(al, sc.depth_alpha_min) : S(0);
      im.t_final[q] = t;
      im.last[q] = last[p];
    }
  }
}

template <typename S>
void backward_tile(const Scene<S>& sc, const Shape<S>* sh, int tile, const ImageGrads<S>& gi, const S* t_final,
                   const S* depth_sum, const int32_t* last_in, S* gbuf, double* g_bg) {
  const int x0 = (tile % sc.tiles_x) * TILE, y0 = (tile / sc.tiles_x) * TILE;
  const int nrows = std::min(TILE, sc.height - y0), ncols = std::min(TILE, sc.width - x0);
  alignas(64) S T[TILE_PX];       // transmittance after the entry being visited
  alignas(64) S gC[NF][TILE_PX];  // dL/dC
  // dL/dT_final * T_final + sum_f dL/dC_f * (sum of f_j alpha_j T_j over the entries behind)
  alignas(64) S R[TILE_PX];
  alignas(64) int32_t last[TILE_PX];
  int row_max[TILE];
  int max_last = 0;
  double bg_acc[3] = {0, 0, 0};
  for (int r = 0; r < TILE; ++r) {
    row_max[r] = 0;
    for (int l = 0; l < TILE; ++l) {
      const int p = r * TILE + l;
      last[p] = 0;
      T[p] = S(1);
      R[p] = S(0);
      for (int f = 0; f < NF; ++f) gC[f][p] = S(0);
      if (r >= nrows || l >= ncols) continue;
      const int64_t q = static_cast<int64_t>(y0 + r) * sc.width + (x0 + l);
      // the chain rule through rgb = C_rgb + t bg, alpha = 1 - t, depth = D / alpha
      const S t = t_final[q], al = S(1) - t;
      S g_t = gi.alpha ? -gi.alpha[q] : S(0);
      for (int f = 0; f < 3; ++f) {
        const S g = gi.rgb ? gi.rgb[q * 3 + f] : S(0);
        gC[f][p] = g;
        g_t += g * sc.bg[f];
        bg_acc[f] += static_cast<double>(g) * static_cast<double>(t);
      }
      S g_d = gi.depth_sum ? gi.depth_sum[q] : S(0);
      if (gi.depth && al >= sc.depth_alpha_min) {
        const S inv = S(1) / std::max(al, sc.depth_alpha_min), gd = gi.depth[q];
        g_d += gd * inv;
        g_t += gd * depth_sum[q] * inv * inv;  // -dL/dalpha of D / alpha
      }
      gC[NF - 1][p] = g_d;
      T[p] = t;
      last[p] = last_in[q];
      R[p] = g_t * t;
      row_max[r] = std::max(row_max[r], last[p]);
    }
    max_last = std::max(max_last, row_max[r]);
  }
  if (g_bg)
    for (int f = 0; f < 3; ++f) g_bg[f] += bg_acc[f];

  const int start = sc.offsets[tile];
  // the next pair prepared before this one's pixels (see forward_tile)
  Pair<S> next = max_last > 0 ? Pair<S>(sc, sh, sc.ids[start + max_last - 1], x0, y0, ncols, nrows) : Pair<S>();
  for (int k = max_last - 1; k >= 0; --k) {
    const Pair<S> cur = next;
    if (k > 0) next = Pair<S>(sc, sh, sc.ids[start + k - 1], x0, y0, ncols, nrows);
    const int64_t g = cur.g;
    const S u = cur.u, v = cur.v, a = cur.a, b = cur.b, c = cur.c, o = cur.o;
    const Reach<S>& reach = cur.reach;
    if (reach.r0 > reach.r1) continue;
    S fv[NF];
    for (int f = 0; f < 3; ++f) fv[f] = sc.colors[3 * g + f];
    fv[3] = sc.depths[g];
    const S ha = S(0.5) * a;
    // a pair whose rows all lie past every pixel's last contributor adds nothing
    bool touched = false;
    for (int r = reach.r0; r <= reach.r1; ++r) touched |= k < row_max[r];
    if (!touched) continue;
    // Per-lane partial sums over the rows, reduced once per (tile, Gaussian): dL/dsigma times 1, ly,
    // ly^2 (ly, lx: the pixel's offset from the tile's centre) and the feature weights, from which
    // the moments of dL/dsigma about the Gaussian's mean, and so the mean, conic and opacity
    // gradients follow. One vector of lanes at a time over all the rows, the sums in registers.
    alignas(64) S m0[TILE], m1[TILE], m2[TILE];
    alignas(64) S s_f[NF][TILE];
    {
      using V = Vec<S>;
      using I = IVec<S>;
      constexpr int VL = VLANES<S>;
      V iota;
      for (int l = 0; l < VL; ++l) iota[l] = S(l);
      for (int l0 = 0; l0 < TILE; l0 += VL) {
        const V dx = (iota + S(x0 + l0)) - u;
        V a0{}, a1{}, a2{}, f0{}, f1{}, f2{}, f3{};
        // the rows the ellipse reaches within these VL columns (none: the sums stay 0)
        const Reach<S> part(sh[g], u, v, b, c, x0 + l0, y0, std::min(VL, std::max(ncols - l0, 0)), nrows);
        for (int r = std::max(part.r0, reach.r0); r <= std::min(part.r1, reach.r1); ++r) {
          if (k >= row_max[r]) continue;
          const S dy = S(y0 + r) - v, ly = S(r) - S(0.5 * (TILE - 1));
          const S hb = b * dy, hc = S(0.5) * c * dy * dy, ly2 = ly * ly;
          const int p = r * TILE + l0;
          const V sig = (ha * dx + hb) * dx + hc;
          const V G = exp_neg_vec(sig);
          const V araw = o * G;
          const V al = araw < sc.alpha_max ? araw : V{} + sc.alpha_max;
          I lastp;
          if constexpr (sizeof(S) == 4) {
            lastp = load_vec<I>(last + p);
          } else {
            typedef int32_t I4 __attribute__((vector_size(16)));
            lastp = __builtin_convertvector(load_vec<I4>(last + p), I);
          }
          const I ok = (lastp > k) & (sig >= S(0)) & (al >= sc.alpha_min);
          const V inv = S(1) / (S(1) - al);
          const V Tp = load_vec<V>(T + p), Rp = load_vec<V>(R + p);
          const V Ti = Tp * inv;
          const V g0 = load_vec<V>(gC[0] + p), g1 = load_vec<V>(gC[1] + p);
          const V g2 = load_vec<V>(gC[2] + p), g3 = load_vec<V>(gC[3] + p);
          const V gf = (((S(0) + g0 * fv[0]) + g1 * fv[1]) + g2 * fv[2]) + g3 * fv[3];  // dL/dC . f_g
          const V dLda = gf * Ti - Rp * inv;
          const V w_ok = ok ? al * Ti : V{};
          store_vec(R + p, V(Rp + w_ok * gf));
          f0 += w_ok * g0;
          f1 += w_ok * g1;
          f2 += w_ok * g2;
          f3 += w_ok * g3;
          store_vec(T + p, V(ok ? Ti : Tp));  // T_i where this Gaussian contributed
          const I live = ok & (araw <= sc.alpha_max);  // clamped alpha has no gradient
          // dL/dsigma; where live, alpha = o G, so dL/do = G dL/dalpha = -dsig / o
          const V dsig = live ? -al * dLda : V{};
          a0 += dsig;
          a1 += ly * dsig;
          a2 += ly2 * dsig;
        }
        store_vec(m0 + l0, a0);
        store_vec(m1 + l0, a1);
        store_vec(m2 + l0, a2);
        store_vec(s_f[0] + l0, f0);
        store_vec(s_f[1] + l0, f1);
        store_vec(s_f[2] + l0, f2);
        store_vec(s_f[3] + l0, f3);
      }
    }
    // Moments about the tile centre: n0 = sum dsig, nx = sum lx dsig, ...
    S n0 = 0, nx = 0, nxx = 0, ny = 0, nxy = 0, nyy = 0, sf[NF] = {};
    for (int l = 0; l < TILE; ++l) {
      const S lx = S(l) - S(0.5 * (TILE - 1));
      n0 += m0[l];
      nx += lx * m0[l];
      nxx += lx * lx * m0[l];
      ny += m1[l];
      nxy += lx * m1[l];
      nyy += m2[l];
      for (int f = 0; f < NF; ++f) sf[f] += s_f[f][l];
    }
    // ... and about the mean (d = (ex + lx, ey + ly)); sigma = 1/2 (a dx^2 + 2 b dx dy + c dy^2)
    const S ex = S(x0) + S(0.5 * (TILE - 1)) - u, ey = S(y0) + S(0.5 * (TILE - 1)) - v;
    const S mx = ex * n0 + nx, my = ey * n0 + ny;
    const S mxx = ex * (ex * n0 + S(2) * nx) + nxx;
    const S mxy = ex * ey * n0 + ex * ny + ey * nx + nxy;
    const S myy = ey * (ey * n0 + S(2) * ny) + nyy;
    // o > alpha_min here (Reach reaches no row otherwise), so -n0 / o is finite
    const S tot[ND] = {-(a * mx + b * my), -(b * mx + c * my), S(0.5) * mxx, mxy, S(0.5) * myy, -n0 / o,
                       sf[0], sf[1], sf[2], sf[3]};
    S* dst = gbuf + ND * g;
    for (int d = 0; d < ND; ++d) dst[d] += tot[d];
  }
}

template <typename S>
Scene<S> make_scene(const S* means2d, const S* conics, const S* opacity, const S* colors, const S* depths,
                    const int32_t* offsets, const int32_t* ids, int64_t n, int32_t width,
                    int32_t height, double alpha_min, double alpha_max, double t_min,
                    double depth_alpha_min, const S* bg, const uint8_t* pixel_mask) {
  Scene<S> sc{means2d, conics, opacity, colors, depths, offsets, ids, n, width, height,
              (width + TILE - 1) / TILE, (height + TILE - 1) / TILE,
              static_cast<S>(alpha_min), static_cast<S>(alpha_max), static_cast<S>(t_min),
              static_cast<S>(depth_alpha_min), {S(0), S(0), S(0)}, pixel_mask};
  if (bg)
    for (int f = 0; f < 3; ++f) sc.bg[f] = bg[f];
  return sc;
}

template <typename S>
int forward(const Scene<S>& sc, int32_t n_chunks, const Images<S>& im) {
  try {
    const std::vector<Shape<S>> sh = shapes(sc);
    for_each_tile(sc, n_chunks, [&](int tile, int) { forward_tile(sc, sh.data(), tile, im); }, [](int) {});
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

// Per-Gaussian gradients, one array per input of the forward.
template <typename S>
struct Grads {
  S* means2d;   // (N, 2)
  S* conics;    // (N, 3)
  S* opacity;   // (N,)
  S* colors;    // (N, 3)
  S* depths;    // (N,)
};

// scratch: (n_chunks, N, ND), any content: each chunk zeroes its own and accumulates its tiles
// there; then the chunks are summed per Gaussian in chunk order (bitwise reproducible for a given
// thread count) into g. g_bg: (n_chunks, 3) zeroed, or null.
template <typename S>
int backward(const Scene<S>& sc, int32_t n_chunks, const ImageGrads<S>& gi, const S* t_final,
             const S* depth_sum, const int32_t* last, S* scratch, const Grads<S>& g, double* g_bg) {
  try {
    const int64_t per_chunk = sc.n * ND;
    const std::vector<Shape<S>> sh = shapes(sc);
    for_each_tile(
        sc, n_chunks,
        [&](int tile, int chunk) {
          backward_tile(sc, sh.data(), tile, gi, t_final, depth_sum, last, scratch + chunk * per_chunk,
                        g_bg ? g_bg + 3 * chunk : nullptr);
        },
        [&](int chunk) { std::fill_n(scratch + chunk * per_chunk, per_chunk, S(0)); });
    at::parallel_for(0, sc.n, 2048, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        S t[ND];
        for (int d = 0; d < ND; ++d) t[d] = scratch[ND * i + d];
        for (int c = 1; c < n_chunks; ++c)
          for (int d = 0; d < ND; ++d) t[d] += scratch[c * per_chunk + ND * i + d];
        g.means2d[2 * i] = t[0];
        g.means2d[2 * i + 1] = t[1];
        for (int d = 0; d < 3; ++d) g.conics[3 * i + d] = t[2 + d];
        g.opacity[i] = t[5];
        for (int d = 0; d < 3; ++d) g.colors[3 * i + d] = t[6 + d];
        g.depths[i] = t[9];
      }
    });
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

// Unsigned keys in the order of the floats (negative ones reversed below the
// positive ones), for a radix sort.
inline uint32_t sort_key(float x) {
  const uint32_t u = std::bit_cast<uint32_t>(x);
  return (u >> 31) ? ~u : (u | 0x80000000u);
}
inline uint64_t sort_key(double x) {
  const uint64_t u = std::bit_cast<uint64_t>(x);
  return (u >> 63) ? ~u : (u | 0x8000000000000000ull);
}

// The indices of the Gaussians with radius > 0, by depth ascending, ties by
// index (as a stable sort): a least-significant-digit radix sort on 8-bit digits,
// which keeps the order of equal keys; digits that all keys share are skipped.
// (-0.0 sorts before +0.0, unlike torch.sort; both lie behind the near plane, radius 0.)
template <typename S>
std::vector<int32_t> depth_order(const S* depth, const int32_t* radii, int64_t n) {
  using K = decltype(sort_key(S()));
  std::vector<int32_t> order, order2;
  std::vector<K> keys, keys2;
  order.reserve(n);
  keys.reserve(n);
  for (int64_t i = 0; i < n; ++i) {
    if (radii[i] <= 0) continue;
    order.push_back(static_cast<int32_t>(i));
    keys.push_back(sort_key(depth[i]));
  }
  const size_t m = order.size();
  order2.resize(m);
  keys2.resize(m);
  for (unsigned shift = 0; shift < 8 * sizeof(K); shift += 8) {
    size_t count[257] = {};
    for (size_t i = 0; i < m; ++i) ++count[((keys[i] >> shift) & 255u) + 1];
    if (std::any_of(count + 1, count + 257, [&](size_t c) { return c == m; })) continue;
    for (int d = 0; d < 256; ++d) count[d + 1] += count[d];
    for (size_t i = 0; i < m; ++i) {
      const size_t dst = count[(keys[i] >> shift) & 255u]++;
      keys2[dst] = keys[i];
      order2[dst] = order[i];
    }
    keys.swap(keys2);
    order.swap(order2);
  }
  return order;
}

// Tile lists by a counting sort: Gaussians visited front to back (depth_order),
// each appended to every tile of its rectangle, so each list is in depth order.
// Both passes run on contiguous chunks of that order, one per thread, with a count
// per (chunk, tile): chunk c's entries of a tile go after those of chunks < c, so
// the lists are the same as a single pass's, whatever the thread count.
template <typename S>
void bin_tiles(const S* depth, const int64_t* rect, const int32_t* radii, int64_t n,
               int32_t tiles_x, int32_t n_tiles, int32_t* offsets, int32_t* ids) {
  const std::vector<int32_t> order = depth_order(depth, radii, n);
  const int64_t m = static_cast<int64_t>(order.size());
  const int n_chunks = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), m / 4096)));
  // cursor[c * (n_tiles + 1) + t + 1]: chunk c's entries in tile t, then where chunk c writes in it
  std::vector<int32_t> cursor(static_cast<size_t>(n_chunks) * (n_tiles + 1), 0);
  auto chunk_range = [&](int c) { return std::pair<int64_t, int64_t>(m * c / n_chunks, m * (c + 1) / n_chunks); };
  at::parallel_for(0, n_chunks, 1, [&](int64_t cb, int64_t ce) {
    for (int64_t c = cb; c < ce; ++c) {
      int32_t* cur = cursor.data() + c * (n_tiles + 1);
      const auto [begin, end] = chunk_range(static_cast<int>(c));
      for (int64_t i = begin; i < end; ++i) {
        const int64_t* r = rect + 4 * order[i];
        for (int64_t ty = r[1] / TILE; ty <= r[3] / TILE; ++ty)
          for (int64_t tx = r[0] / TILE; tx <= r[2] / TILE; ++tx) ++cur[ty * tiles_x + tx + 1];
      }
    }
  });
  // offsets: the tiles' starts; each chunk's cursor: its start within each tile
  int32_t total = 0;
  for (int32_t t = 0; t < n_tiles; ++t) {
    offsets[t] = total;
    for (int c = 0; c < n_chunks; ++c) {
      int32_t* cell = cursor.data() + c * (n_tiles + 1) + t + 1;
      const int32_t count = *cell;
      *cell = total;
      total += count;
    }
  }
  offsets[n_tiles] = total;
  at::parallel_for(0, n_chunks, 1, [&](int64_t cb, int64_t ce) {
    for (int64_t c = cb; c < ce; ++c) {
      int32_t* cur = cursor.data() + c * (n_tiles + 1) + 1;
      const auto [begin, end] = chunk_range(static_cast<int>(c));
      for (int64_t i = begin; i < end; ++i) {
        const int32_t g = order[i];
        const int64_t* r = rect + 4 * g;
        for (int64_t ty = r[1] / TILE; ty <= r[3] / TILE; ++ty)
          for (int64_t tx = r[0] / TILE; tx <= r[2] / TILE; ++tx) ids[cur[ty * tiles_x + tx]++] = g;
      }
    }
  });
}

}  // namespace

extern "C" {

int t2m_raster_abi_version() { return ABI_VERSION; }
int t2m_raster_tile_size() { return TILE; }
int t2m_raster_num_features() { return NF; }
int t2m_raster_grad_slots() { return ND; }

// The number of (tile, Gaussian) pairs the binning will list: the tiles of each
// rectangle of a Gaussian with radius > 0 (the size of t2m_raster_bin's ids).
int64_t t2m_raster_count_pairs(const int64_t* rect, const int32_t* radii, int64_t n) {
  int64_t total = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (radii[i] <= 0) continue;
    const int64_t* r = rect + 4 * i;
    total += (r[2] / TILE - r[0] / TILE + 1) * (r[3] / TILE - r[1] / TILE + 1);
  }
  return total;
}

#define T2M_RASTER_ENTRY(S, SUFFIX)                                                          \
  int t2m_raster_bin_##SUFFIX(const S* depth, const int64_t* rect, const int32_t* radii,     \
                              int64_t n, int32_t tiles_x, int32_t n_tiles, int32_t* offsets,  \
                              int32_t* ids) {                                                 \
    try {                                                                                      \
      bin_tiles(depth, rect, radii, n, tiles_x, n_tiles, offsets, ids);                        \
      return 0;                                                                                \
    } catch (const std::exception&) {                                                          \
      return 1;                                                                                \
    }                                                                                          \
  }                                                                                            \
  int t2m_raster_forward_##SUFFIX(const S* means2d, const S* conics, const S* opacity,       \
                                  const S* colors, const S* depths, const int32_t* offsets,   \
                                  const int32_t* ids,                                          \
                                  int64_t n, int32_t width, int32_t height, double alpha_min,  \
                                  double alpha_max, double t_min, double depth_alpha_min,      \
                                  const S* bg, const uint8_t* pixel_mask, int32_t n_chunks,    \
                                  S* rgb, S* depth, S* alpha, S* depth_sum, S* t_final,        \
                                  int32_t* last) {                                             \
    const Scene<S> sc = make_scene(means2d, conics, opacity, colors, depths, offsets, ids, n,  \
                                   width, height, alpha_min, alpha_max, t_min,                 \
                                   depth_alpha_min, bg, pixel_mask);                           \
    return forward<S>(sc, n_chunks, Images<S>{rgb, depth, alpha, depth_sum, t_final, last});   \
  }                                                                                            \
  int t2m_raster_backward_##SUFFIX(const S* means2d, const S* conics, const S* opacity,      \
                                   const S* colors, const S* depths, const int32_t* offsets,  \
                                   const int32_t* ids, int64_t n, int32_t width,              \
                                   int32_t height, double alpha_min, double alpha_max,        \
                                   double t_min, double depth_alpha_min, const S* bg,         \
                                   int32_t n_chunks, const S* g_rgb, const S* g_depth,        \
                                   const S* g_alpha, const S* g_depth_sum, const S* t_final,  \
                                   const S* depth_sum, const int32_t* last, S* scratch,       \
                                   S* g_means2d, S* g_conics, S* g_opacity, S* g_colors,       \
                                   S* g_depths, double* g_bg) {                                \
    const Scene<S> sc = make_scene(means2d, conics, opacity, colors, depths, offsets, ids, n,  \
                                   width, height, alpha_min, alpha_max, t_min,                 \
                                   depth_alpha_min, bg, nullptr);                              \
    return backward<S>(sc, n_chunks, ImageGrads<S>{g_rgb, g_depth, g_alpha, g_depth_sum},      \
                       t_final, depth_sum, last, scratch,                                     \
                       Grads<S>{g_means2d, g_conics, g_opacity, g_colors, g_depths}, g_bg);    \
  }

T2M_RASTER_ENTRY(float, f32)
T2M_RASTER_ENTRY(double, f64)

}  // extern "C"
