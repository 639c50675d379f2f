// The rotation matrix of a unit quaternion (w, x, y, z) and its Jacobian, shared by the
// projection (Gaussian rotations) and the deformation terms (anchor rotations); the
// same formula as t2m.geometry.se3._quat_matrix.
#pragma once

namespace t2m_quat {

// R (row-major 3x3) of the unit quaternion qh = (w, x, y, z).
template <typename S>
inline void matrix(const S* qh, S* R) {
  const S w = qh[0], x = qh[1], y = qh[2], z = qh[3];
  R[0] = 1 - 2 * (y * y + z * z);
  R[1] = 2 * (x * y - w * z);
  R[2] = 2 * (x * z + w * y);
  R[3] = 2 * (x * y + w * z);
  R[4] = 1 - 2 * (x * x + z * z);
  R[5] = 2 * (y * z - w * x);
  R[6] = 2 * (x * z - w * y);
  R[7] = 2 * (y * z + w * x);
  R[8] = 1 - 2 * (x * x + y * y);
}

// dL/dq for q = (unnormalised) quaternion with qh = q / |q|, qinv = 1 / |q|, from G = dL/dR (row-major).
template <typename S>
inline void matrix_grad(const S* qh, S qinv, const S* G, S* g_q) {
  const S w = qh[0], x = qh[1], y = qh[2], z = qh[3];
  S gh[4];
  gh[0] = 2 * (-z * G[1] + y * G[2] + z * G[3] - x * G[5] - y * G[6] + x * G[7]);
  gh[1] = 2 * (y * G[1] + z * G[2] + y * G[3] - 2 * x * G[4] - w * G[5] + z * G[6] + w * G[7] - 2 * x * G[8]);
  gh[2] = 2 * (-2 * y * G[0] + x * G[1] + w * G[2] + x * G[3] + z * G[5] - w * G[6] + z * G[7] - 2 * y * G[8]);
  gh[3] = 2 * (-2 * z * G[0] - w * G[1] + x * G[2] + w * G[3] - 2 * z * G[4] + y * G[5] + x * G[6] + y * G[7]);
  const S dot = gh[0] * w + gh[1] * x + gh[2] * y + gh[3] * z;
  for (int k = 0; k < 4; ++k) g_q[k] = (gh[k] - qh[k] * dot) * qinv;
}

}  // namespace t2m_quat
