// The deformation terms of the mapper's loss (L_def, paper §2.3; t2m/mapping/losses.py) in one pass,
// forward and hand-written backward, over the anchor graph.
//
// Per anchor c (of M) with neighbours idx[c, 0..k) and weights w[c, 0..k) (constants):
//   p_c = anchors_c + translation_c;  q̂_c = normalize((1, 0, 0, 0) + dquat_c);  R_c = R(q̂_c)
//   rigid = mean_cj w_cj |(p_j - p_c) - R_c R0_c^T (p0_j - p0_c)|      (rigidity_loss)
//   iso   = mean_cj w_cj | sqrt(|p_j - p_c|^2 + eps) - d_cj |          (isometry_loss)
//   rot   = mean_cj sqrt(w_cj |B_c - B_j|_F^2 + eps),  B = R0 R^T          (rotation_loss)
// means over all M k entries; p0, R0 the anchors' state at the frame's start. The torch
// versions (the reference of the tests) take ~60 small ops forward and backward, ≈ 2 ms per
// mapper iteration at 137 anchors, nearly all of it per-op overhead; here the loops are
// serial (no parallel region to wake) and the sums in double. The backward gives dL/d translation
// and dL/d dquat (the gradient of |x| is 0 at x = 0 and that of |s - d| is 0 at s = d, as torch's).

#include <cmath>
#include <cstdint>
#include <exception>
#include <vector>

#include "quat.h"

namespace {

constexpr double EPS = 1e-20;  // losses._ROT_EPS

// One anchor's state now: position, normalised quaternion, 1 / |1 + dq|, rotation.
template <typename S>
struct Anchor {
  S p[3], qh[4], qinv, R[9];

  Anchor(const S* anchors, const S* translation, const S* dquat, int64_t c) {
    for (int r = 0; r < 3; ++r) p[r] = anchors[3 * c + r] + translation[3 * c + r];
    const S q[4] = {S(1) + dquat[4 * c], dquat[4 * c + 1], dquat[4 * c + 2], dquat[4 * c + 3]};
    // in double: -ffast-math may turn a float 1/sqrt into an approximate rsqrt
    const double n = std::sqrt(static_cast<double>(q[0]) * q[0] + static_cast<double>(q[1]) * q[1] +
                               static_cast<double>(q[2]) * q[2] + static_cast<double>(q[3]) * q[3]);
    qinv = static_cast<S>(1.0 / n);
    for (int k = 0; k < 4; ++k) qh[k] = static_cast<S>(q[k] / n);
    t2m_quat::matrix(qh, R);
  }
};

// A = R R0^T (row-major 3x3)
template <typename S>
inline void rel(const S* R, const S* R0, S* A) {
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) A[3 * a + b] = R[3 * a] * R0[3 * b] + R[3 * a + 1] * R0[3 * b + 1] + R[3 * a + 2] * R0[3 * b + 2];
}

template <typename S>
std::vector<Anchor<S>> anchors_now(const S* anchors, const S* translation, const S* dquat, int64_t m) {
  std::vector<Anchor<S>> out;
  out.reserve(m);
  for (int64_t c = 0; c < m; ++c) out.emplace_back(anchors, translation, dquat, c);
  return out;
}

struct Graph {
  const int64_t* idx;
  int64_t m;
  int32_t k;
};

// The per-edge quantities both passes need.
template <typename S>
struct Edge {
  double d[3], d0[3], e[3], ne, s, D[9], Dn2;

  Edge(const Anchor<S>& ac, const Anchor<S>& aj, const S* A_c, const S* B_c, const S* B_j, const S* p0, int64_t c,
       int64_t j) {
    double n2 = 0;
    for (int r = 0; r < 3; ++r) {
      d[r] = static_cast<double>(aj.p[r]) - ac.p[r];
      d0[r] = static_cast<double>(p0[3 * j + r]) - p0[3 * c + r];
      n2 += d[r] * d[r];
    }
    double ne2 = 0;
    for (int r = 0; r < 3; ++r) {
      e[r] = d[r] - (A_c[3 * r] * d0[0] + A_c[3 * r + 1] * d0[1] + A_c[3 * r + 2] * d0[2]);
      ne2 += e[r] * e[r];
    }
    ne = std::sqrt(ne2);
    s = std::sqrt(n2 + EPS);
    Dn2 = 0;
    for (int q = 0; q < 9; ++q) {
      D[q] = static_cast<double>(B_c[q]) - B_j[q];
      Dn2 += D[q] * D[q];
    }
  }
};

// A_c = R_c R0_c^T and B_c = A_c^T for every anchor.
template <typename S>
void rel_all(const std::vector<Anchor<S>>& an, const S* R0, std::vector<S>& A, std::vector<S>& B) {
  const size_t m = an.size();
  A.resize(9 * m);
  B.resize(9 * m);
  for (size_t c = 0; c < m; ++c) {
    rel(an[c].R, R0 + 9 * c, A.data() + 9 * c);
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) B[9 * c + 3 * a + b] = A[9 * c + 3 * b + a];
  }
}

template <typename S>
int terms_forward(const S* anchors, const S* translation, const S* dquat, const S* p0, const S* R0, const Graph& gr,
                  const S* w, const S* d_rest, double* out) {
  try {
    const std::vector<Anchor<S>> an = anchors_now(anchors, translation, dquat, gr.m);
    std::vector<S> A, B;
    rel_all(an, R0, A, B);
    double rigid = 0, iso = 0, rot = 0;
    for (int64_t c = 0; c < gr.m; ++c)
      for (int jj = 0; jj < gr.k; ++jj) {
        const int64_t e_id = c * gr.k + jj, j = gr.idx[e_id];
        const double wt = w[e_id];
        const Edge<S> ed(an[c], an[j], A.data() + 9 * c, B.data() + 9 * c, B.data() + 9 * j, p0, c, j);
        rigid += wt * ed.ne;
        iso += wt * std::fabs(ed.s - static_cast<double>(d_rest[e_id]));
        rot += std::sqrt(wt * ed.Dn2 + EPS);
      }
    const double n = static_cast<double>(gr.m) * gr.k;
    out[0] = rigid / n;
    out[1] = iso / n;
    out[2] = rot / n;
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

inline double sign(double x) { return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0); }

// g: dL/d(rigid, iso, rot).
template <typename S>
int terms_backward(const S* anchors, const S* translation, const S* dquat, const S* p0, const S* R0, const Graph& gr,
                   const S* w, const S* d_rest, const double* g, S* g_translation, S* g_dquat) {
  try {
    const std::vector<Anchor<S>> an = anchors_now(anchors, translation, dquat, gr.m);
    std::vector<S> A, B;
    rel_all(an, R0, A, B);
    std::vector<double> gp(3 * gr.m, 0.0), gA(9 * gr.m, 0.0), gB(9 * gr.m, 0.0);
    const double n = static_cast<double>(gr.m) * gr.k;
    const double g_rigid = g[0] / n, g_iso = g[1] / n, g_rot = g[2] / n;
    for (int64_t c = 0; c < gr.m; ++c)
      for (int jj = 0; jj < gr.k; ++jj) {
        const int64_t e_id = c * gr.k + jj, j = gr.idx[e_id];
        const double wt = w[e_id];
        const Edge<S> ed(an[c], an[j], A.data() + 9 * c, B.data() + 9 * c, B.data() + 9 * j, p0, c, j);
        // rigid: e = d - A_c d0, d = p_j - p_c
        const double fr = ed.ne > 0 ? g_rigid * wt / ed.ne : 0.0;
        // iso: |s - d_rest|, s = sqrt(|d|^2 + eps)
        const double fi = g_iso * wt * sign(ed.s - static_cast<double>(d_rest[e_id])) / ed.s;
        for (int r = 0; r < 3; ++r) {
          const double gd = fr * ed.e[r] + fi * ed.d[r];
          gp[3 * j + r] += gd;
          gp[3 * c + r] -= gd;
          // d e / d A_c = -d0^T
          for (int b = 0; b < 3; ++b) gA[9 * c + 3 * r + b] -= fr * ed.e[r] * ed.d0[b];
        }
        // rot: sqrt(w |B_c - B_j|^2 + eps)
        const double fo = g_rot * wt / std::sqrt(wt * ed.Dn2 + EPS);
        for (int q = 0; q < 9; ++q) {
          gB[9 * c + q] += fo * ed.D[q];
          gB[9 * j + q] -= fo * ed.D[q];
        }
      }
    for (int64_t c = 0; c < gr.m; ++c) {
      // A = R R0^T: dL/dR = gA R0;  B = R0 R^T: dL/dR = gB^T R0
      const S* r0 = R0 + 9 * c;
      S G[9];
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
          double v = 0;
          for (int t = 0; t < 3; ++t) v += (gA[9 * c + 3 * a + t] + gB[9 * c + 3 * t + a]) * r0[3 * t + b];
          G[3 * a + b] = static_cast<S>(v);
        }
      t2m_quat::matrix_grad(an[c].qh, an[c].qinv, G, g_dquat + 4 * c);  // d(1 + dq)/d dq = I
      for (int r = 0; r < 3; ++r) g_translation[3 * c + r] = static_cast<S>(gp[3 * c + r]);
    }
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

}  // namespace

extern "C" {

#define T2M_TERMS_ENTRY(S, SUFFIX)                                                                       \
  int t2m_deform_terms_forward_##SUFFIX(const S* anchors, const S* translation, const S* dquat,         \
                                        const S* p0, const S* R0, const int64_t* idx, const S* w,      \
                                        const S* d_rest, int64_t m, int32_t k, double* out) {          \
    return terms_forward<S>(anchors, translation, dquat, p0, R0, Graph{idx, m, k}, w, d_rest, out);    \
  }                                                                                                     \
  int t2m_deform_terms_backward_##SUFFIX(const S* anchors, const S* translation, const S* dquat,        \
                                         const S* p0, const S* R0, const int64_t* idx, const S* w,     \
                                         const S* d_rest, int64_t m, int32_t k, const double* g,       \
                                         S* g_translation, S* g_dquat) {                               \
    return terms_backward<S>(anchors, translation, dquat, p0, R0, Graph{idx, m, k}, w, d_rest, g,      \
                             g_translation, g_dquat);                                                   \
  }

T2M_TERMS_ENTRY(float, f32)
T2M_TERMS_ENTRY(double, f64)

}  // extern "C"
