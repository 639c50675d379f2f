// Fused anchor deformation of the Gaussians (t2m/mapping/deformation.py, paper eqs. 4-5) and its backward.
//
// Per Gaussian i with anchors idx[i, 0..k) and weights w[i, 0..k) (constants):
//   x_i' = x_i + sum_k w_ik t[idx_ik]
//   r_i  = (1, 0, 0, 0) + sum_k w_ik dq[idx_ik],  q_i' = (r_i / |r_i|) (x) q_i   (Hamilton product)
// The same arithmetic, in the same order, as AnchorDeformation.deform (so a zero
// state is the identity, bit for bit). The backward gives dL/dx, dL/dq per
// Gaussian and dL/dt, dL/ddq per anchor, scattered into one buffer per static
// chunk of Gaussians that the caller sums in chunk order (bitwise reproducible
// for a given thread count).

#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>
#include <exception>

namespace {

template <typename S>
struct Blend {
  S r[4], rh[4], inv_norm;  // r, r / |r|, 1 / |r|
  void compute(const S* dquat, const int64_t* idx, const S* w, int k) {
    S d[4] = {0, 0, 0, 0};
    for (int j = 0; j < k; ++j) {
      const S* a = dquat + 4 * idx[j];
      for (int c = 0; c < 4; ++c) d[c] += a[c] * w[j];
    }
    r[0] = S(1) + d[0];
    for (int c = 1; c < 4; ++c) r[c] = S(0) + d[c];
    // In double: -ffast-math turns a float 1/sqrt into an approximate rsqrt, and a zero state must
    // give exactly |r| = 1 (the identity, bit for bit).
    const double norm = std::sqrt(static_cast<double>(r[0]) * r[0] + static_cast<double>(r[1]) * r[1] +
                                  static_cast<double>(r[2]) * r[2] + static_cast<double>(r[3]) * r[3]);
    inv_norm = static_cast<S>(1.0 / norm);
    for (int c = 0; c < 4; ++c) rh[c] = static_cast<S>(r[c] / norm);
  }
};

template <typename S>
inline void hamilton(const S* a, const S* b, S* out) {
  out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
  out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
  out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
  out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}

template <typename S>
int deform_forward(const S* means, const S* quats, const S* translation, const S* dquat, const int64_t* idx,
                   const S* w, int64_t n, int32_t k, S* means_out, S* quats_out) {
  try {
    at::parallel_for(0, n, 4096, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const int64_t* id = idx + k * i;
        const S* wi = w + k * i;
        S t[3] = {0, 0, 0};
        for (int j = 0; j < k; ++j)
          for (int c = 0; c < 3; ++c) t[c] += translation[3 * id[j] + c] * wi[j];
        for (int c = 0; c < 3; ++c) means_out[3 * i + c] = means[3 * i + c] + t[c];
        Blend<S> b;
        b.compute(dquat, id, wi, k);
        hamilton(b.rh, quats + 4 * i, quats_out + 4 * i);
      }
    });
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

// anchor_chunks: (n_chunks, m, 7) doubles, zeroed here: dL/dt (3) and dL/ddq (4) per anchor and chunk.
template <typename S>
int deform_backward(const S* quats, const S* dquat, const int64_t* idx, const S* w, int64_t n, int32_t k,
                    int64_t m, int32_t n_chunks, const S* g_means_out, const S* g_quats_out, S* g_quats,
                    double* anchor_chunks) {
  try {
    at::parallel_for(0, n_chunks, 1, [&](int64_t cb, int64_t ce) {
      for (int64_t chunk = cb; chunk < ce; ++chunk) {
        double* acc = anchor_chunks + 7 * m * chunk;
        for (int64_t a = 0; a < 7 * m; ++a) acc[a] = 0.0;
        const int64_t begin = n * chunk / n_chunks, end = n * (chunk + 1) / n_chunks;
        for (int64_t i = begin; i < end; ++i) {
          const int64_t* id = idx + k * i;
          const S* wi = w + k * i;
          const S* gm = g_means_out + 3 * i;
          const S* gq = g_quats_out + 4 * i;
          const S* q = quats + 4 * i;
          Blend<S> b;
          b.compute(dquat, id, wi, k);
          const S* a = b.rh;
          // q' = L(a) q: dL/dq = L(a)^T g, i.e. conj(a) (x) g
          const S ac[4] = {a[0], -a[1], -a[2], -a[3]};
          hamilton(ac, gq, g_quats + 4 * i);
          // q' = R(q) a: dL/da = R(q)^T g, i.e. g (x) conj(q)
          const S qc[4] = {q[0], -q[1], -q[2], -q[3]};
          S ga[4];
          hamilton(gq, qc, ga);
          const S dot = ga[0] * a[0] + ga[1] * a[1] + ga[2] * a[2] + ga[3] * a[3];
          S gr[4];
          for (int c = 0; c < 4; ++c) gr[c] = (ga[c] - a[c] * dot) * b.inv_norm;
          for (int j = 0; j < k; ++j) {
            double* dst = acc + 7 * id[j];
            for (int c = 0; c < 3; ++c) dst[c] += static_cast<double>(gm[c] * wi[j]);
            for (int c = 0; c < 4; ++c) dst[3 + c] += static_cast<double>(gr[c] * wi[j]);
          }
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

#define T2M_DEFORM_ENTRY(S, SUFFIX)                                                                       \
  int t2m_deform_forward_##SUFFIX(const S* means, const S* quats, const S* translation, const S* dquat,    \
                                  const int64_t* idx, const S* w, int64_t n, int32_t k, S* means_out,      \
                                  S* quats_out) {                                                          \
    return deform_forward<S>(means, quats, translation, dquat, idx, w, n, k, means_out, quats_out);        \
  }                                                                                                        \
  int t2m_deform_backward_##SUFFIX(const S* quats, const S* dquat, const int64_t* idx, const S* w,         \
                                   int64_t n, int32_t k, int64_t m, int32_t n_chunks,                      \
                                   const S* g_means_out, const S* g_quats_out, S* g_quats,                 \
                                   double* anchor_chunks) {                                                \
    return deform_backward<S>(quats, dquat, idx, w, n, k, m, n_chunks, g_means_out, g_quats_out, g_quats,  \
                              anchor_chunks);                                                              \
  }

T2M_DEFORM_ENTRY(float, f32)
T2M_DEFORM_ENTRY(double, f64)

}  // extern "C"
