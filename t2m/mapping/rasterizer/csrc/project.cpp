// Fused EWA projection of 3D Gaussians (forward) and its hand-written backward.
//
// The same arithmetic as t2m/mapping/rasterizer/projection.py (the torch path,
// the reference of the tests), one Gaussian at a time instead of ~60 tensor
// ops over all of them. Per Gaussian (mean mu, quaternion q, log-scales, logit):
//   P = R mu + t;  z' = z if z > near else 1;  (u, v) = (fx x/z' + cx, fy y/z' + cy)
//   xc, yc = x/z', y/z' clamped to the frustum widened by `margin` of the image per side
//   M = R_q(q/|q|) diag(exp(log_s));  W = R M
//   A0 = fx/z' (W_0 - xc W_2),  A1 = fy/z' (W_1 - yc W_2)         (rows of J R R_q S)
//   S2 = [[A0.A0 + lp, A0.A1], [A0.A1, A1.A1 + lp]];  conic = S2^-1 (1/det := 1 if det <= 0)
//   opacity = sigmoid(logit);  depth = z
// plus the culling radius and the binning rectangle (no gradient). The backward
// takes dL/d(means2d, conic, opacity, depth) and gives dL/d(mu, q, log_s, logit)
// per Gaussian and dL/d(R, t) summed over them: per chunk of Gaussians (chunk
// c = its share of a static split), summed by the caller in chunk order, so the
// result is bitwise reproducible for a given thread count (as the compositor's).
//
// Built with -ffast-math: the finiteness test reads the exponent bits, which
// the compiler cannot assume away.

#include <ATen/Parallel.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <exception>

#include "quat.h"

namespace {

inline bool finite_bits(float v) {
  return (std::bit_cast<uint32_t>(v) & 0x7f800000u) != 0x7f800000u;
}
inline bool finite_bits(double v) {
  return (std::bit_cast<uint64_t>(v) & 0x7ff0000000000000ull) != 0x7ff0000000000000ull;
}

template <typename S>
struct Cam {
  S R[9], t[3];
  S fx, fy, cx, cy;
  S lox, hix, loy, hiy;  // clamp limits of x/z and y/z
  S near, lowpass, sigma_radius, alpha_min, big;
  int width, height;
};

template <typename S>
Cam<S> make_cam(const S* T, const S* K, int32_t width, int32_t height, double near, double lowpass,
                double sigma_radius, double margin, double alpha_min) {
  Cam<S> c;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) c.R[3 * r + k] = T[4 * r + k];
    c.t[r] = T[4 * r + 3];
  }
  c.fx = K[0];
  c.fy = K[4];
  c.cx = K[2];
  c.cy = K[5];
  const S mx = static_cast<S>(margin * width), my = static_cast<S>(margin * height);
  c.lox = (S(-0.5) - mx - c.cx) / c.fx;
  c.hix = (S(width) - S(0.5) + mx - c.cx) / c.fx;
  c.loy = (S(-0.5) - my - c.cy) / c.fy;
  c.hiy = (S(height) - S(0.5) + my - c.cy) / c.fy;
  c.near = static_cast<S>(near);
  c.lowpass = static_cast<S>(lowpass);
  c.sigma_radius = static_cast<S>(sigma_radius);
  c.alpha_min = static_cast<S>(alpha_min);
  c.big = static_cast<S>(4 * std::max(width, height));
  c.width = width;
  c.height = height;
  return c;
}

// d clamp(x, lo, hi) / dx as torch computes minimum(maximum(x, lo), hi): 1 inside, 1/2 at a tie, 0 outside.
template <typename S>
inline S clamp_grad(S x, S lo, S hi) {
  const S m = std::max(x, lo);
  const S g_max = x > lo ? S(1) : (x == lo ? S(0.5) : S(0));
  const S g_min = m < hi ? S(1) : (m == hi ? S(0.5) : S(0));
  return g_max * g_min;
}

// Everything the forward computes for one Gaussian, kept for its backward.
template <typename S>
struct Gauss {
  S P[3], zs, iz, xn, yn, xc, yc;
  bool in_front;
  S qh[4], qinv;  // normalised quaternion, 1/|q|
  S Rq[9], s[3], M[9], W[9], A0[3], A1[3];
  S sxx, sxy, syy, det, id;
  bool ok_det;
  S o;

  void compute(const Cam<S>& c, const S* mu, const S* q, const S* ls, S logit) {
    for (int r = 0; r < 3; ++r)
      P[r] = c.R[3 * r] * mu[0] + c.R[3 * r + 1] * mu[1] + c.R[3 * r + 2] * mu[2] + c.t[r];
    in_front = P[2] > c.near;
    zs = in_front ? P[2] : S(1);
    iz = S(1) / zs;
    xn = P[0] * iz;
    yn = P[1] * iz;
    xc = std::min(std::max(xn, c.lox), c.hix);
    yc = std::min(std::max(yn, c.loy), c.hiy);
    const S qn = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    qinv = S(1) / qn;
    for (int k = 0; k < 4; ++k) qh[k] = q[k] * qinv;
    t2m_quat::matrix(qh, Rq);
    for (int k = 0; k < 3; ++k) s[k] = std::exp(ls[k]);
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) M[3 * r + k] = Rq[3 * r + k] * s[k];
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k)
        W[3 * r + k] = c.R[3 * r] * M[k] + c.R[3 * r + 1] * M[3 + k] + c.R[3 * r + 2] * M[6 + k];
    const S fz = c.fx * iz, gz = c.fy * iz;
    for (int k = 0; k < 3; ++k) {
      A0[k] = fz * (W[k] - xc * W[6 + k]);
      A1[k] = gz * (W[3 + k] - yc * W[6 + k]);
    }
    sxx = A0[0] * A0[0] + A0[1] * A0[1] + A0[2] * A0[2] + c.lowpass;
    sxy = A0[0] * A1[0] + A0[1] * A1[1] + A0[2] * A1[2];
    syy = A1[0] * A1[0] + A1[1] * A1[1] + A1[2] * A1[2] + c.lowpass;
    det = sxx * syy - sxy * sxy;
    ok_det = det > 0;
    id = S(1) / (ok_det ? det : S(1));
    o = S(1) / (S(1) + std::exp(-logit));
  }
};

template <typename S>
void forward_one(const Cam<S>& c, const S* mu, const S* q, const S* ls, S logit, S* m2, S* con, S* op,
                 S* dep, int32_t* radius, int64_t* rect) {
  Gauss<S> g;
  g.compute(c, mu, q, ls, logit);
  const S u = c.fx * g.xn + c.cx, v = c.fy * g.yn + c.cy;
  m2[0] = u;
  m2[1] = v;
  con[0] = g.syy * g.id;
  con[1] = -g.sxy * g.id;
  con[2] = g.sxx * g.id;
  *op = g.o;
  *dep = g.P[2];
  // Footprint: the min(3, k) sigma ellipse, k = sqrt(2 ln(o / alpha_min)) (projection.py).
  S k = std::sqrt(S(2) * std::log(std::max(g.o / c.alpha_min, S(1))));
  k = std::min(k, c.sigma_radius);
  const S ex = k * std::sqrt(std::max(g.sxx, S(0))), ey = k * std::sqrt(std::max(g.syy, S(0)));
  const bool finite = finite_bits(u) && finite_bits(v) && finite_bits(con[0]) && finite_bits(con[1]) &&
                      finite_bits(con[2]) && finite_bits(ex) && finite_bits(ey);
  S x0 = 0, x1 = 0, y0 = 0, y1 = 0;
  if (finite) {
    x0 = std::ceil(std::clamp(u - ex, -c.big, c.big));
    x1 = std::floor(std::clamp(u + ex, -c.big, c.big));
    y0 = std::ceil(std::clamp(v - ey, -c.big, c.big));
    y1 = std::floor(std::clamp(v + ey, -c.big, c.big));
  }
  const bool on_image = (x1 >= 0) && (x0 <= S(c.width - 1)) && (y1 >= 0) && (y0 <= S(c.height - 1));
  const bool keep = g.in_front && g.ok_det && (g.o >= c.alpha_min) && on_image && finite && (k > 0);
  rect[0] = static_cast<int64_t>(std::clamp(x0, S(0), S(c.width - 1)));
  rect[1] = static_cast<int64_t>(std::clamp(y0, S(0), S(c.height - 1)));
  rect[2] = static_cast<int64_t>(std::clamp(x1, S(0), S(c.width - 1)));
  rect[3] = static_cast<int64_t>(std::clamp(y1, S(0), S(c.height - 1)));
  const S mid = S(0.5) * (g.sxx + g.syy);
  const S lam = mid + std::sqrt(std::max(mid * mid - g.det, S(0)));
  const S rad = std::ceil(c.sigma_radius * std::sqrt(std::max(lam, S(0))));
  *radius = (keep && finite_bits(rad)) ? static_cast<int32_t>(std::clamp(rad, S(1), S(1 << 30))) : 0;
}

// dL/d(mu, q, log_s, logit) of one Gaussian; dL/dR (9) and dL/dt (3) added to pose[12].
template <typename S>
void backward_one(const Cam<S>& c, const S* mu, const S* q, const S* ls, S logit, const S* g_m2,
                  const S* g_con, S g_op, S g_dep, S* g_mu, S* g_q, S* g_ls, S* g_logit, double* pose) {
  Gauss<S> g;
  g.compute(c, mu, q, ls, logit);
  *g_logit = g_op * g.o * (S(1) - g.o);
  // conic = (syy, -sxy, sxx) / det
  S g_sxx = g_con[2] * g.id, g_syy = g_con[0] * g.id, g_sxy = -g_con[1] * g.id;
  if (g.ok_det) {
    const S g_id = g_con[0] * g.syy - g_con[1] * g.sxy + g_con[2] * g.sxx;
    const S g_det = -g_id * g.id * g.id;
    g_sxx += g_det * g.syy;
    g_syy += g_det * g.sxx;
    g_sxy -= S(2) * g_det * g.sxy;
  }
  S g_A0[3], g_A1[3];
  for (int k = 0; k < 3; ++k) {
    g_A0[k] = S(2) * g_sxx * g.A0[k] + g_sxy * g.A1[k];
    g_A1[k] = S(2) * g_syy * g.A1[k] + g_sxy * g.A0[k];
  }
  const S fz = c.fx * g.iz, gz = c.fy * g.iz;
  S g_W[9], g_iz = 0, g_xc = 0, g_yc = 0;
  for (int k = 0; k < 3; ++k) {
    const S B0 = g.W[k] - g.xc * g.W[6 + k], B1 = g.W[3 + k] - g.yc * g.W[6 + k];
    const S g_B0 = fz * g_A0[k], g_B1 = gz * g_A1[k];
    g_iz += c.fx * g_A0[k] * B0 + c.fy * g_A1[k] * B1;
    g_W[k] = g_B0;
    g_W[3 + k] = g_B1;
    g_W[6 + k] = -g.xc * g_B0 - g.yc * g_B1;
    g_xc -= g_B0 * g.W[6 + k];
    g_yc -= g_B1 * g.W[6 + k];
  }
  const S g_xn = c.fx * g_m2[0] + g_xc * clamp_grad(g.xn, c.lox, c.hix);
  const S g_yn = c.fy * g_m2[1] + g_yc * clamp_grad(g.yn, c.loy, c.hiy);
  S g_P[3];
  g_P[0] = g_xn * g.iz;
  g_P[1] = g_yn * g.iz;
  g_iz += g_xn * g.P[0] + g_yn * g.P[1];
  g_P[2] = g_dep + (g.in_front ? -g_iz * g.iz * g.iz : S(0));
  // W = R M: dL/dM = R^T dL/dW, dL/dR += dL/dW M^T
  S g_M[9];
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k)
      g_M[3 * r + k] = c.R[r] * g_W[k] + c.R[3 + r] * g_W[3 + k] + c.R[6 + r] * g_W[6 + k];
  // P = R mu + t
  for (int r = 0; r < 3; ++r) {
    g_mu[r] = c.R[r] * g_P[0] + c.R[3 + r] * g_P[1] + c.R[6 + r] * g_P[2];
    for (int k = 0; k < 3; ++k) {
      pose[3 * r + k] += static_cast<double>(g_P[r] * mu[k] + g_W[3 * r] * g.M[3 * k] +
                                             g_W[3 * r + 1] * g.M[3 * k + 1] + g_W[3 * r + 2] * g.M[3 * k + 2]);
    }
    pose[9 + r] += static_cast<double>(g_P[r]);
  }
  // M = R_q diag(s), s = exp(log_s)
  S G[9];
  for (int k = 0; k < 3; ++k) {
    S gs = 0;
    for (int r = 0; r < 3; ++r) {
      G[3 * r + k] = g_M[3 * r + k] * g.s[k];
      gs += g_M[3 * r + k] * g.Rq[3 * r + k];
    }
    g_ls[k] = gs * g.s[k];
  }
  // R_q of the unit quaternion (w, x, y, z), then through q / |q|
  t2m_quat::matrix_grad(g.qh, g.qinv, G, g_q);
}

template <typename S>
int project_forward(const S* means, const S* quats, const S* log_scales, const S* logits, const S* T,
                    const S* K, int64_t n, int32_t width, int32_t height, double near, double lowpass,
                    double sigma_radius, double margin, double alpha_min, S* means2d, S* conics, S* opacity,
                    S* depth, int32_t* radii, int64_t* rect) {
  try {
    const Cam<S> c = make_cam(T, K, width, height, near, lowpass, sigma_radius, margin, alpha_min);
    at::parallel_for(0, n, 2048, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i)
        forward_one(c, means + 3 * i, quats + 4 * i, log_scales + 3 * i, logits[i], means2d + 2 * i,
                    conics + 3 * i, opacity + i, depth + i, radii + i, rect + 4 * i);
    });
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

// pose_chunks: (n_chunks, 12) doubles, dL/dR row-major then dL/dt, per static chunk of Gaussians.
template <typename S>
int project_backward(const S* means, const S* quats, const S* log_scales, const S* logits, const S* T,
                     const S* K, int64_t n, int32_t width, int32_t height, double near, double lowpass,
                     double sigma_radius, double margin, double alpha_min, int32_t n_chunks, const S* g_m2,
                     const S* g_con, const S* g_op, const S* g_dep, S* g_means, S* g_quats, S* g_ls,
                     S* g_logits, double* pose_chunks) {
  try {
    const Cam<S> c = make_cam(T, K, width, height, near, lowpass, sigma_radius, margin, alpha_min);
    at::parallel_for(0, n_chunks, 1, [&](int64_t cb, int64_t ce) {
      for (int64_t chunk = cb; chunk < ce; ++chunk) {
        double* pose = pose_chunks + 12 * chunk;
        for (int k = 0; k < 12; ++k) pose[k] = 0.0;
        const int64_t begin = n * chunk / n_chunks, end = n * (chunk + 1) / n_chunks;
        for (int64_t i = begin; i < end; ++i) {
          const S* gm = g_m2 + 2 * i;
          const S* gc = g_con + 3 * i;
          if (gm[0] == 0 && gm[1] == 0 && gc[0] == 0 && gc[1] == 0 && gc[2] == 0 && g_op[i] == 0 &&
              g_dep[i] == 0) {  // culled or untouched: nothing flows back
            for (int k = 0; k < 3; ++k) g_means[3 * i + k] = g_ls[3 * i + k] = 0;
            for (int k = 0; k < 4; ++k) g_quats[4 * i + k] = 0;
            g_logits[i] = 0;
            continue;
          }
          backward_one(c, means + 3 * i, quats + 4 * i, log_scales + 3 * i, logits[i], gm, gc, g_op[i],
                       g_dep[i], g_means + 3 * i, g_quats + 4 * i, g_ls + 3 * i, g_logits + i, pose);
        }
      }
    });
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

}  // namespace

extern "C" {

#define T2M_PROJECT_ENTRY(S, SUFFIX)                                                                   \
  int t2m_project_forward_##SUFFIX(const S* means, const S* quats, const S* log_scales, const S* logits, \
                                   const S* T, const S* K, int64_t n, int32_t width, int32_t height,    \
                                   double near, double lowpass, double sigma_radius, double margin,     \
                                   double alpha_min, S* means2d, S* conics, S* opacity, S* depth,        \
                                   int32_t* radii, int64_t* rect) {                                     \
    return project_forward<S>(means, quats, log_scales, logits, T, K, n, width, height, near, lowpass,  \
                              sigma_radius, margin, alpha_min, means2d, conics, opacity, depth, radii,  \
                              rect);                                                                    \
  }                                                                                                     \
  int t2m_project_backward_##SUFFIX(const S* means, const S* quats, const S* log_scales,                \
                                    const S* logits, const S* T, const S* K, int64_t n, int32_t width,  \
                                    int32_t height, double near, double lowpass, double sigma_radius,   \
                                    double margin, double alpha_min, int32_t n_chunks, const S* g_m2,   \
                                    const S* g_con, const S* g_op, const S* g_dep, S* g_means,          \
                                    S* g_quats, S* g_ls, S* g_logits, double* pose_chunks) {            \
    return project_backward<S>(means, quats, log_scales, logits, T, K, n, width, height, near, lowpass, \
                               sigma_radius, margin, alpha_min, n_chunks, g_m2, g_con, g_op, g_dep,     \
                               g_means, g_quats, g_ls, g_logits, pose_chunks);                          \
  }

T2M_PROJECT_ENTRY(float, f32)
T2M_PROJECT_ENTRY(double, f64)

}  // extern "C"
