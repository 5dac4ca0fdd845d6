"""The numba side of `finhil.plant.kernel` (imported only when the kernel is used): the
compiled functions, at module level so that numba caches them on disk."""

from __future__ import annotations

import math

import numba
import numpy as np

from finhil.plant.kernel_layout import (
    N_DIM,
    N_PAR,
    P_IX,
    P_IXY,
    P_IXZ,
    P_IY,
    P_IYZ,
    P_IZ,
    P_M,
    P_MX,
    P_MY,
    P_MZ,
    P_PROP,
    P_PROP_ARGS,
    P_WB,
    P_XG,
    P_YG,
    P_ZG,
)

jit = numba.njit(cache=True, fastmath=False, error_model="python", nogil=True)

@jit
def prop(par, u, rps):
    a0, a1, a2, a3 = par[P_PROP_ARGS], par[P_PROP_ARGS + 1], par[P_PROP_ARGS + 2], par[
        P_PROP_ARGS + 3]
    if par[P_PROP] == 1.0:
        # finhil.plant.propulsion.make, npsauv2: cd, k, ct_scale, denom
        n = 2.0 * math.pi * rps
        kn = a1 * n
        xprop = a0 * (kn * abs(kn) - u * abs(u))
        sign_n = 1.0 if n >= 0 else -1.0
        return xprop, -u + sign_n * (math.sqrt(a2 * kn * kn + u * u) - abs(u)) / a3
    # gertler_hagen: a, b, c, speed_per_rps
    uc = a3 * rps
    xprop = a0 * u * abs(u) + a1 * abs(u) * uc + a2 * uc * abs(uc)
    return xprop, uc - u

@jit
def rhs(d, par, strips, minv, x, ctrl, out):
    """finhil.plant.dynamics._make_rhs, term for term: the derivative of x into out."""
    u, v, w, p, q, r, phi, theta = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    psi = x[11]
    ds, db, dr, rps = ctrl[0], ctrl[1], ctrl[2], ctrl[3]
    (Xpp, Xqq, Xrr, Xpr, Xwq, Xvp, Xvr, Xqds, Xqdb, Xrdr, Xvv, Xww, Xvdr, Xwds, Xwdb,
     Xdsds, Xdbdb, Xdrdr, Xqdsn, Xwdsn, Xdsdsn) = (
        d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10], d[11], d[12],
        d[13], d[14], d[15], d[16], d[17], d[18], d[19], d[20])
    (Ypq, Yqr, Yp, Yr, Yvq, Ywp, Ywr, Ystar, Yv, Yvw, Ydr, Yrn, Yvn, Ydrn) = (
        d[21], d[22], d[23], d[24], d[25], d[26], d[27], d[28], d[29], d[30], d[31],
        d[32], d[33], d[34])
    (Zpp, Zpr, Zrr, Zq, Zvp, Zvr, Zstar, Zw, Zvv, Zds, Zdb, Zqn, Zwn, Zdsn) = (
        d[35], d[36], d[37], d[38], d[39], d[40], d[41], d[42], d[43], d[44], d[45],
        d[46], d[47], d[48])
    (Kpq, Kqr, Kp, Kr, Kvq, Kwp, Kwr, Kstar, Kv, Kvw, Kdr, Kpn, Kn) = (
        d[49], d[50], d[51], d[52], d[53], d[54], d[55], d[56], d[57], d[58], d[59],
        d[60], d[61])
    (Mpp, Mpr, Mrr, Mq, Mvp, Mvr, Mstar, Mw, Mvv, Mds, Mdb, Mqn, Mwn, Mdsn) = (
        d[62], d[63], d[64], d[65], d[66], d[67], d[68], d[69], d[70], d[71], d[72],
        d[73], d[74], d[75])
    (Npq, Nqr, Np, Nr, Nvq, Nwp, Nwr, Nstar, Nv, Nvw, Ndr, Nrn, Nvn, Ndrn) = (
        d[76], d[77], d[78], d[79], d[80], d[81], d[82], d[83], d[84], d[85], d[86],
        d[87], d[88], d[89])
    m, xg, yg, zg = par[P_M], par[P_XG], par[P_YG], par[P_ZG]
    Ix, Iy, Iz, Ixy, Iyz, Ixz = (par[P_IX], par[P_IY], par[P_IZ], par[P_IXY], par[P_IYZ],
                                 par[P_IXZ])

    xprop, eu = prop(par, u, rps)
    uu = u * u
    pp, qq, rr = p * p, q * q, r * r

    X = (Xpp * pp + Xqq * qq + Xrr * rr + Xpr * p * r
         + Xwq * w * q + Xvp * v * p + Xvr * v * r
         + u * q * (Xqds * ds + Xqdb * db) + Xrdr * u * r * dr
         + Xvv * v * v + Xww * w * w + Xvdr * u * v * dr + u * w * (Xwds * ds + Xwdb * db)
         + uu * (Xdsds * ds * ds + Xdbdb * db * db + Xdrdr * dr * dr)
         + eu * (Xqdsn * q * ds + Xwdsn * w * ds + Xdsdsn * u * ds * ds)
         + xprop)
    Y = (Ypq * p * q + Yqr * q * r + Yp * u * p + Yr * u * r + Yvq * v * q + Ywp * w * p
         + Ywr * w * r + Ystar * uu + Yv * u * v + Yvw * v * w + Ydr * uu * dr
         + eu * (Yrn * r + Yvn * v + Ydrn * u * dr))
    Z = (Zpp * pp + Zpr * p * r + Zrr * rr + Zq * u * q + Zvp * v * p + Zvr * v * r
         + Zstar * uu + Zw * u * w + Zvv * v * v + uu * (Zds * ds + Zdb * db)
         + eu * (Zqn * q + Zwn * w + Zdsn * u * ds))
    K = (Kpq * p * q + Kqr * q * r + Kp * u * p + Kr * u * r + Kvq * v * q + Kwp * w * p
         + Kwr * w * r + Kstar * uu + Kv * u * v + Kvw * v * w + Kdr * uu * dr
         + eu * (Kpn * p + Kn * u))
    M = (Mpp * pp + Mpr * p * r + Mrr * rr + Mq * u * q + Mvp * v * p + Mvr * v * r
         + Mstar * uu + Mw * u * w + Mvv * v * v + uu * (Mds * ds + Mdb * db)
         + eu * (Mqn * q + Mwn * w + Mdsn * u * ds))
    N = (Npq * p * q + Nqr * q * r + Np * u * p + Nr * u * r + Nvq * v * q + Nwp * w * p
         + Nwr * w * r + Nstar * uu + Nv * u * v + Nvw * v * w + Ndr * uu * dr
         + eu * (Nrn * r + Nvn * v + Ndrn * u * dr))

    for i in range(strips.shape[0]):
        xi, hy, bz = strips[i, 0], strips[i, 1], strips[i, 2]
        vx = v + xi * r
        wx = w - xi * q
        v2 = vx * vx
        w2 = wx * wx
        s2 = v2 + w2
        if abs(s2) > 1e-40:
            g = (hy * v2 + bz * w2) / math.sqrt(s2)
            Y -= g * vx
            Z -= g * wx
            M += xi * g * wx
            N -= xi * g * vx

    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    wb = par[P_WB]
    mx, my, mz = par[P_MX], par[P_MY], par[P_MZ]
    X -= wb * sth
    Y += wb * cth * sph
    Z += wb * cth * cph
    K += my * cth * cph - mz * cth * sph
    M -= mz * sth + mx * cth * cph
    N += mx * cth * sph + my * sth

    X -= m * (-v * r + w * q - xg * (qq + rr) + yg * p * q + zg * p * r)
    Y -= m * (u * r - w * p + xg * p * q - yg * (pp + rr) + zg * q * r)
    Z -= m * (-u * q + v * p + xg * p * r + yg * q * r - zg * (pp + qq))
    K -= ((Iz - Iy) * q * r - p * q * Ixz + (rr - qq) * Iyz + p * r * Ixy
          + m * (yg * (-u * q + v * p) - zg * (u * r - w * p)))
    M -= ((Ix - Iz) * r * p - q * r * Ixy + (pp - rr) * Ixz + q * p * Iyz
          + m * (zg * (-v * r + w * q) - xg * (-u * q + v * p)))
    N -= ((Iy - Ix) * p * q - r * p * Iyz + (qq - pp) * Ixy + r * q * Ixz
          + m * (xg * (u * r - w * p) - yg * (-v * r + w * q)))

    for i in range(6):
        out[i] = (minv[i, 0] * X + minv[i, 1] * Y + minv[i, 2] * Z + minv[i, 3] * K
                  + minv[i, 4] * M + minv[i, 5] * N)

    tth = sth / cth
    qs_rc = q * sph + r * cph
    spsi, cpsi = math.sin(psi), math.cos(psi)
    out[6] = p + qs_rc * tth
    out[7] = q * cph - r * sph
    out[8] = (u * cpsi * cth + v * (cpsi * sth * sph - spsi * cph)
              + w * (cpsi * sth * cph + spsi * sph))
    out[9] = (u * spsi * cth + v * (spsi * sth * sph + cpsi * cph)
              + w * (spsi * sth * cph - cpsi * sph))
    out[10] = -u * sth + v * cth * sph + w * cth * cph
    out[11] = qs_rc / cth

@jit
def rk4(d, par, strips, minv, x, ctrl, dt, out):
    """finhil.plant.integrate.rk4_step: one classical step of x into out."""
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    y = np.empty(12)
    rhs(d, par, strips, minv, x, ctrl, k1)
    h = 0.5 * dt
    for i in range(12):
        y[i] = x[i] + h * k1[i]
    rhs(d, par, strips, minv, y, ctrl, k2)
    for i in range(12):
        y[i] = x[i] + h * k2[i]
    rhs(d, par, strips, minv, y, ctrl, k3)
    for i in range(12):
        y[i] = x[i] + dt * k3[i]
    rhs(d, par, strips, minv, y, ctrl, k4)
    s = dt / 6.0
    for i in range(12):
        out[i] = x[i] + s * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])

@jit
def _split(c):
    """The constant vector of `finhil.plant.kernel.constants`: dim | par | minv | strips."""
    d = c[0:N_DIM]
    par = c[N_DIM:N_DIM + N_PAR]
    minv = c[N_DIM + N_PAR:N_DIM + N_PAR + 36].reshape((6, 6))
    strips = c[N_DIM + N_PAR + 36:].reshape((-1, 3))
    return d, par, strips, minv


@jit
def rk4_io(c, io):
    """One RK4 step: io = x (12) | controls (4) | dt | x after the step (12)."""
    d, par, strips, minv = _split(c)
    rk4(d, par, strips, minv, io[0:12], io[12:16], io[16], io[17:29])


@jit
def rhs_io(c, io):
    """The derivative: io = x (12) | controls (4) | unused | dx/dt (12)."""
    d, par, strips, minv = _split(c)
    rhs(d, par, strips, minv, io[0:12], io[12:16], io[17:29])


@jit
def servo(a, r, target, wn, z, rmax, lim, h, substeps):
    """finhil.plant.servo.FinServo.advance's sub-steps: (angle, rate, sum of angles,
    rate limited, position limited)."""
    total = 0.0
    rate_limited = False
    pos_limited = False
    for _ in range(substeps):
        r += h * (wn * wn * (target - a) - 2.0 * z * wn * r)
        if r > rmax:
            r = rmax
            rate_limited = True
        elif r < -rmax:
            r = -rmax
            rate_limited = True
        a += h * r
        if a >= lim:
            a = lim
            r = min(r, 0.0)
            pos_limited = True
        elif a <= -lim:
            a = -lim
            r = max(r, 0.0)
            pos_limited = True
        total += a
    return a, r, total, rate_limited, pos_limited


# ---- the plant in an environment (finhil.plant.sea_plant, finhil.plant.wave_loads)

@jit
def wave_loads(t, x, comps, wstrips, second_order, lift, F):
    """finhil.plant.wave_loads.loads, term for term: the wave forces and moments into F (6);
    `lift`: Yv, Zw, Kv, Mw, Nv (dimensional)."""
    phi, theta, psi = x[6], x[7], x[11]
    xn, ye, zd = x[8], x[9], x[10]
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    r00, r10, r20 = cpsi * cth, spsi * cth, -sth
    r01, r11, r21 = cpsi * sth * sph - spsi * cph, spsi * sth * sph + cpsi * cph, cth * sph
    r02, r12, r22 = cpsi * sth * cph + spsi * sph, spsi * sth * cph - cpsi * sph, cth * cph
    X = 0.0
    Y = 0.0
    Z = 0.0
    M = 0.0
    N = 0.0
    vy = 0.0
    vz = 0.0
    for j in range(wstrips.shape[0]):
        xj, cx, cy, cz = wstrips[j, 0], wstrips[j, 1], wstrips[j, 2], wstrips[j, 3]
        share = wstrips[j, 4]
        px = xn + xj * r00
        py = ye + xj * r10
        pz = zd + xj * r20
        if pz < 0.0:
            pz = 0.0
        an = 0.0
        ae = 0.0
        ad = 0.0
        un = 0.0
        ue = 0.0
        ud = 0.0
        s2 = 0.0
        for i in range(comps.shape[0]):
            a, w, k, cc, sc = comps[i, 0], comps[i, 1], comps[i, 2], comps[i, 3], comps[i, 4]
            e = math.exp(-k * pz)
            th = w * t - k * (px * cc + py * sc) + comps[i, 5]
            sin_th = math.sin(th)
            cos_th = math.cos(th)
            amp = comps[i, 6] * e
            ah = -amp * sin_th
            an += ah * cc
            ae += ah * sc
            ad += amp * cos_th
            vel = a * w * e
            uh = vel * cos_th
            un += uh * cc
            ue += uh * sc
            ud += vel * sin_th
            if second_order:
                s2 += comps[i, 7] * e * e
        f2 = -cz * s2
        fx = cx * (an * r00 + ae * r10 + ad * r20) + f2 * r20
        fy = cy * (an * r01 + ae * r11 + ad * r21) + f2 * r21
        fz = cz * (an * r02 + ae * r12 + ad * r22) + f2 * r22
        X += fx
        Y += fy
        Z += fz
        M -= xj * fz
        N += xj * fy
        vy += share * (un * r01 + ue * r11 + ud * r21)
        vz += share * (un * r02 + ue * r12 + ud * r22)
    u = x[0]
    Y -= lift[0] * u * vy
    Z -= lift[1] * u * vz
    K = 0.0
    K -= lift[2] * u * vy
    M -= lift[3] * u * vz
    N -= lift[4] * u * vy
    F[0] = X
    F[1] = Y
    F[2] = Z
    F[3] = K
    F[4] = M
    F[5] = N


@jit
def rhs_sea(d, par, strips, minv, comps, wstrips, second_order, lift, x, ctrl, t, cn, ce,
            out):
    """finhil.plant.sea_plant.f_sea: the calm derivative, the wave loads through minv, the
    current on ẋ, ẏ."""
    rhs(d, par, strips, minv, x, ctrl, out)
    F = np.empty(6)
    wave_loads(t, x, comps, wstrips, second_order, lift, F)
    for i in range(6):
        out[i] += (minv[i, 0] * F[0] + minv[i, 1] * F[1] + minv[i, 2] * F[2]
                   + minv[i, 3] * F[3] + minv[i, 4] * F[4] + minv[i, 5] * F[5])
    out[8] += cn
    out[9] += ce


@jit
def rk4_sea_io(c, comps, wstrips, lift, io):
    """finhil.plant.sea_plant.rk4_sea_reference: io = x (12) | controls (4) | dt | x after the
    step (12) | t | current north | current east | second order (0/1)."""
    d, par, strips, minv = _split(c)
    x = io[0:12]
    ctrl = io[12:16]
    dt = io[16]
    t, cn, ce = io[29], io[30], io[31]
    so = io[32] != 0.0
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    y = np.empty(12)
    h = 0.5 * dt
    rhs_sea(d, par, strips, minv, comps, wstrips, so, lift, x, ctrl, t, cn, ce, k1)
    for i in range(12):
        y[i] = x[i] + h * k1[i]
    rhs_sea(d, par, strips, minv, comps, wstrips, so, lift, y, ctrl, t + h, cn, ce, k2)
    for i in range(12):
        y[i] = x[i] + h * k2[i]
    rhs_sea(d, par, strips, minv, comps, wstrips, so, lift, y, ctrl, t + h, cn, ce, k3)
    for i in range(12):
        y[i] = x[i] + dt * k3[i]
    rhs_sea(d, par, strips, minv, comps, wstrips, so, lift, y, ctrl, t + dt, cn, ce, k4)
    s = dt / 6.0
    out = io[17:29]
    for i in range(12):
        out[i] = x[i] + s * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


@jit
def wave_loads_io(comps, wstrips, lift, io):
    """The wave loads alone: io = x (12) | t | second order (0/1) | F (6)."""
    wave_loads(io[12], io[0:12], comps, wstrips, io[13] != 0.0, lift, io[14:20])
