"""Scalar quaternion kernels, compiled by numba and shared by every other layer.

Conventions: scalar first ``q = [w, x, y, z]``, Hamilton product, ``q`` rotates body
vectors into the world, rotation vectors ``p = angle * axis`` in radians, and the manifold
operators are a *left* (global) perturbation ``q ⊕ p = exp(p) ⊗ q``.

The kernels take and return plain floats (tuples), or write into a caller-provided ``out``
array, so that the filter's hot loop allocates nothing. The public, vectorised functions in
:mod:`qukf.quaternion` loop over leading axes and call these same kernels.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit

# Below this rotation angle (rad) the exponential map uses its Taylor series in a^2 through
# a^8: the first term left out, a^10 / 3715891200 (cos) and a^10 / 81749606400 (sin), is below
# 3e-20 at the threshold, far under double precision. The series needs neither the square root
# nor sin/cos (most rotations a filter applies are this small: rates times one sample time,
# sigma-point spreads), and the closed form sin(a/2)/a would be 0/0 at exactly zero.
SMALL_ANGLE_RAD = 0.1
# log() uses the series of atan(t)/t in t^2 = |q_v|^2 / w^2 through t^10 below this t^2
# (about 3.6 deg): the first term left out, t^12 / 13, is below 1e-19. Below it the angle needs
# no square root and no atan2.
SMALL_TAN_HALF_ANGLE_SQ = 1e-3


@jit
def mul4(
    pw: float, px: float, py: float, pz: float, qw: float, qx: float, qy: float, qz: float
) -> tuple[float, float, float, float]:
    """Hamilton product ``p ⊗ q`` on components (paper eq. (8))."""
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


@jit
def exp3(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector ``v`` (rad): ``[cos(|v|/2), sin(|v|/2) v/|v|]``."""
    a2 = vx * vx + vy * vy + vz * vz
    if a2 < SMALL_ANGLE_RAD * SMALL_ANGLE_RAD:
        # cos(a/2) = sum (-1)^k a^2k / (4^k (2k)!),  sin(a/2)/a = sum (-1)^k a^2k / (2^(2k+1) (2k+1)!),
        # by Horner in a^2, multiplying by the reciprocals (folded into constants): a chain of
        # divisions would cost more than the sin and cos it replaces.
        c = 1.0 - a2 * (1.0 / 8.0) * (1.0 - a2 * (1.0 / 48.0) * (1.0 - a2 * (1.0 / 120.0)
                                                                  * (1.0 - a2 * (1.0 / 224.0))))
        s = 0.5 * (1.0 - a2 * (1.0 / 24.0) * (1.0 - a2 * (1.0 / 80.0) * (1.0 - a2 * (1.0 / 168.0)
                                                                          * (1.0 - a2 * (1.0 / 288.0)))))
    else:
        a = math.sqrt(a2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return c, s * vx, s * vy, s * vz


@jit
def log4(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Rotation vector (rad) of ``q``, the shortest one: ``|result| <= pi``.

    ``q`` is first flipped to ``w >= 0`` (``q`` and ``-q`` are the same rotation). The angle
    ``2 atan2(|q_v|, w)`` is well conditioned everywhere, including near pi where ``w -> 0``,
    and it does not need ``q`` to be exactly unit. For small angles (``t = |q_v| / w`` below
    ``sqrt(SMALL_TAN_HALF_ANGLE_SQ)``) ``atan2(n, w)/n = atan(t) / (t w)`` is replaced by its
    series ``(1 - t^2/3 + t^4/5 - ...) / w``.
    """
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n2 = x * x + y * y + z * z
    if n2 < SMALL_TAN_HALF_ANGLE_SQ * (w * w):
        inv_w = 1.0 / w  # the only division on this branch
        t2 = n2 * inv_w * inv_w
        series = 1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0 - t2 * (1.0 / 11.0)))))
        k = 2.0 * inv_w * series
    else:
        n = math.sqrt(n2)
        k = 2.0 * math.atan2(n, w) / n
    return k * x, k * y, k * z


@jit
def boxplus4(qw: float, qx: float, qy: float, qz: float, vx: float, vy: float,
             vz: float) -> tuple[float, float, float, float]:
    """``q ⊕ v = exp(v) ⊗ q`` (eq. (12)) on components, renormalised; ``v`` rad.

    The scalar form the filters' loops call with indices into their arrays: passing slices
    instead would build an array view per call, which costs more than the arithmetic.
    """
    ew, ex, ey, ez = exp3(vx, vy, vz)
    w, x, y, z = mul4(ew, ex, ey, ez, qw, qx, qy, qz)
    inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * inv, x * inv, y * inv, z * inv


@jit
def boxminus4(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float,
              bz: float) -> tuple[float, float, float]:
    """``a ⊖ b = log(a ⊗ b^-1)`` (eq. (13)) on components, rad; independent of the signs of a, b."""
    w, x, y, z = mul4(aw, ax, ay, az, bw, -bx, -by, -bz)
    return log4(w, x, y, z)


@jit
def boxplus_into(q: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out = q ⊕ v = exp(v) ⊗ q`` (eq. (12)), renormalised; ``q`` (4,), ``v`` (3,) rad."""
    out[0], out[1], out[2], out[3] = boxplus4(q[0], q[1], q[2], q[3], v[0], v[1], v[2])


@jit
def boxminus_into(q1: np.ndarray, q2: np.ndarray, out: np.ndarray) -> None:
    """``out = q1 ⊖ q2 = log(q1 ⊗ q2^-1)`` (eq. (13)), rad; independent of the signs of q1, q2."""
    out[0], out[1], out[2] = boxminus4(q1[0], q1[1], q1[2], q1[3], q2[0], q2[1], q2[2], q2[3])


@jit
def to_matrix_into(q: np.ndarray, out: np.ndarray) -> None:
    """Body-to-world rotation ``R = I + 2 w [v]x + 2 [v]x^2`` (second line of eq. (9))."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@jit
def rotate3(q: np.ndarray, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """``R(q) v`` for a body vector ``v``, without forming the matrix."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    # v + 2 w (q_v x v) + 2 q_v x (q_v x v), the expansion of R = I + 2w[v]x + 2[v]x^2.
    tx = y * vz - z * vy
    ty = z * vx - x * vz
    tz = x * vy - y * vx
    return (
        vx + 2.0 * (w * tx + y * tz - z * ty),
        vy + 2.0 * (w * ty + z * tx - x * tz),
        vz + 2.0 * (w * tz + x * ty - y * tx),
    )


@jit
def unrotate3(q: np.ndarray, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """``R(q)^T v`` for a world vector ``v`` (into the body frame), without forming the matrix.

    The rotation by ``q^-1 = [w, -q_v]``: ``v - 2 w (q_v x v) + 2 q_v x (q_v x v)``.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    tx = y * vz - z * vy
    ty = z * vx - x * vz
    tz = x * vy - y * vx
    return (
        vx + 2.0 * (-w * tx + y * tz - z * ty),
        vy + 2.0 * (-w * ty + z * tx - x * tz),
        vz + 2.0 * (-w * tz + x * ty - y * tx),
    )


@jit
def from_matrix_into(R: np.ndarray, out: np.ndarray) -> None:
    """Unit quaternion (``w >= 0``) of a rotation matrix, by Shepperd's method.

    Eq. (10) divides by ``4 w`` and fails for rotations near pi. Shepperd's method takes the
    largest of ``4w^2, 4x^2, 4y^2, 4z^2`` (all computable from the trace and diagonal) and
    divides only by that one, which is at least 1.
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w = 0.25 * s
        x = (R[2, 1] - R[1, 2]) / s
        y = (R[0, 2] - R[2, 0]) / s
        z = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        w = (R[2, 1] - R[1, 2]) / s
        x = 0.25 * s
        y = (R[0, 1] + R[1, 0]) / s
        z = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 0.0))
        w = (R[0, 2] - R[2, 0]) / s
        x = (R[0, 1] + R[1, 0]) / s
        y = 0.25 * s
        z = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 0.0))
        w = (R[1, 0] - R[0, 1]) / s
        x = (R[0, 2] + R[2, 0]) / s
        y = (R[1, 2] + R[2, 1]) / s
        z = 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    out[0] = w * inv
    out[1] = x * inv
    out[2] = y * inv
    out[3] = z * inv


# Cyclic Jacobi on the symmetric 4x4 matrix of the quaternion mean: a sweep annihilates each of
# the 6 off-diagonal entries once; convergence is quadratic, so 3-5 sweeps bring the
# off-diagonal mass below round-off. Stop when it is below JACOBI_REL_TOL^2 of the whole
# (squared Frobenius norms); JACOBI_MAX_SWEEPS bounds the loop for a non-finite input.
JACOBI_REL_TOL = 1e-17
JACOBI_MAX_SWEEPS = 30


@jit
def symmetric_eig4_into(A: np.ndarray, V: np.ndarray) -> None:
    """Eigen-decomposition of a symmetric 4x4 ``A`` in place by cyclic Jacobi rotations.

    On return the diagonal of ``A`` holds the eigenvalues (unordered) and the columns of
    ``V`` (4, 4) the orthonormal eigenvectors. Jacobi is used rather than LAPACK's ``syevd``
    because for a 4x4 it needs no workspace, no copies and no call overhead: about 24
    plane rotations of a few dozen flops each. Each rotation zeroes ``A[p, q]`` with the
    angle of Numerical Recipes' ``jacobi`` (``t = tan``, chosen of modulus <= 1, which keeps
    the rotation accurate).
    """
    for r in range(4):
        for c in range(4):
            V[r, c] = 1.0 if r == c else 0.0
    for _ in range(JACOBI_MAX_SWEEPS):
        off = 0.0
        total = 0.0
        for r in range(4):
            total += A[r, r] * A[r, r]
            for c in range(r + 1, 4):
                off += A[r, c] * A[r, c]
        total += 2.0 * off
        if not off > JACOBI_REL_TOL * JACOBI_REL_TOL * total:  # also stops on NaN
            return
        for p in range(3):
            for q in range(p + 1, 4):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                # t = sgn(theta) / (|theta| + sqrt(theta^2 + 1)), the smaller root of
                # t^2 + 2 theta t - 1 = 0; for a huge theta, t ~ 1 / (2 theta).
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                cs = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * cs
                tau = sn / (1.0 + cs)
                A[p, p] -= t * apq
                A[q, q] += t * apq
                A[p, q] = 0.0
                A[q, p] = 0.0
                for r in range(4):
                    if r != p and r != q:
                        arp, arq = A[r, p], A[r, q]
                        A[r, p] = arp - sn * (arq + tau * arp)
                        A[p, r] = A[r, p]
                        A[r, q] = arq + sn * (arp - tau * arq)
                        A[q, r] = A[r, q]
                for r in range(4):
                    vrp, vrq = V[r, p], V[r, q]
                    V[r, p] = vrp - sn * (vrq + tau * vrp)
                    V[r, q] = vrq + sn * (vrp - tau * vrq)


# The quaternion mean first tries power iteration from the first sample (the sigma points'
# centre, already close), at most MEAN_POWER_ITERATIONS steps, and accepts its vector once the
# residual bound certifies it to MEAN_CERTIFIED_RAD (see _power_mean4_into); otherwise, or
# with a negative weight, Jacobi decides.
MEAN_POWER_ITERATIONS = 12
MEAN_CERTIFIED_RAD = 1e-12


@jit
def _power_mean4_into(A: np.ndarray, v0: np.ndarray, out: np.ndarray) -> bool:
    """Top eigenvector of the positive semi-definite 4x4 ``A`` by power iteration from ``v0``.

    Returns True, with the unit vector in ``out``, once it is certified: for a unit ``v``,
    ``mu = v^T A v`` and ``r = |A v - mu v|``, some eigenvalue lies within ``r`` of ``mu``; as
    every eigenvalue but the largest is at most ``tr A - lambda_1`` (``A`` is PSD), when
    ``g = 2 mu - tr A - r > r`` that eigenvalue is the largest and the angle to its
    eigenvector is at most ``r / g`` (Davis-Kahan). Accepts when ``r <= MEAN_CERTIFIED_RAD g``;
    returns False when that does not happen within ``MEAN_POWER_ITERATIONS`` steps (a small
    eigenvalue gap: widely spread samples).
    """
    tr = A[0, 0] + A[1, 1] + A[2, 2] + A[3, 3]
    nrm = math.sqrt(v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2] + v0[3] * v0[3])
    v0_, v1_, v2_, v3_ = v0[0] / nrm, v0[1] / nrm, v0[2] / nrm, v0[3] / nrm
    for _ in range(MEAN_POWER_ITERATIONS):
        w0 = A[0, 0] * v0_ + A[0, 1] * v1_ + A[0, 2] * v2_ + A[0, 3] * v3_
        w1 = A[1, 0] * v0_ + A[1, 1] * v1_ + A[1, 2] * v2_ + A[1, 3] * v3_
        w2 = A[2, 0] * v0_ + A[2, 1] * v1_ + A[2, 2] * v2_ + A[2, 3] * v3_
        w3 = A[3, 0] * v0_ + A[3, 1] * v1_ + A[3, 2] * v2_ + A[3, 3] * v3_
        mu = v0_ * w0 + v1_ * w1 + v2_ * w2 + v3_ * w3
        r0, r1, r2, r3 = w0 - mu * v0_, w1 - mu * v1_, w2 - mu * v2_, w3 - mu * v3_
        r = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3)
        nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3)
        if not nw > 0.0:
            return False
        v0_, v1_, v2_, v3_ = w0 / nw, w1 / nw, w2 / nw, w3 / nw
        g = 2.0 * mu - tr - r
        if g > r and r <= MEAN_CERTIFIED_RAD * g:
            out[0], out[1], out[2], out[3] = v0_, v1_, v2_, v3_
            return True
    return False


@jit
def weighted_mean_into(qs: np.ndarray, weights: np.ndarray, out: np.ndarray) -> None:
    """Weighted quaternion mean (eq. (14)), Markley's eigenvector method.

    ``qs`` (m, 4), ``weights`` (m,). The mean is the unit eigenvector of
    ``A = sum_i w_i q_i q_i^T`` with the largest eigenvalue; ``A`` is unchanged when any
    ``q_i`` changes sign, so the mean does not depend on the signs of the inputs. Of the two
    eigenvector signs, the one with ``out . qs[0] >= 0`` is returned. The eigenvector comes
    from certified power iteration (:func:`_power_mean4_into`; for samples a few degrees
    apart, a handful of 4x4 products) when every weight is non-negative, else, or when that
    does not certify, from Jacobi (:func:`symmetric_eig4_into`). Two 4x4 scratch arrays,
    nothing per sample.
    """
    A = np.zeros((4, 4))
    nonneg = True
    for i in range(qs.shape[0]):
        wi = weights[i]
        if wi < 0.0:
            nonneg = False
        for r in range(4):
            a = wi * qs[i, r]
            for c in range(r, 4):
                A[r, c] += a * qs[i, c]
    for r in range(4):
        for c in range(r):
            A[r, c] = A[c, r]
    if not (nonneg and _power_mean4_into(A, qs[0], out)):
        V = np.empty((4, 4))
        symmetric_eig4_into(A, V)
        top = 0
        for r in range(1, 4):
            if A[r, r] > A[top, top]:
                top = r
        for r in range(4):
            out[r] = V[r, top]
    d = 0.0
    nrm = 0.0
    for r in range(4):
        d += out[r] * qs[0, r]
        nrm += out[r] * out[r]
    inv = (1.0 if d >= 0.0 else -1.0) / math.sqrt(nrm)
    for r in range(4):
        out[r] *= inv
