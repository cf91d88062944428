"""Compiled (numba) values and exact Jacobians of the vehicle model's planar step and
quasi-static placement, and of the :class:`~tnt_drake.costfield.GridField` lookup they use.

Why: the Drake refinement backend asks for values and Jacobians at every SNOPT
evaluation, on 40-80 poses at a time. By numpy forward-mode dual numbers (the
reference: ``QuasiStatic6DoF._attitude_jacobian_dual``, ``_planar_step_jacobians_dual``)
each call issues a few hundred small array operations; in ``tnt-drake plan`` they were
about 60 % of the refinement (issue 13). Here the same formulas run in one loop over
the points with their derivatives written out by the chain rule:

* the field lookup of :func:`tnt_drake.costfield.field._evaluate` at order 1 (clamp to
  the domain box, per-cell power basis in Horner order, zero gradient in a clamped
  direction with the border counted inside, the out-of-domain penalty);
* the placement of :func:`tnt_drake.vehicle.model._attitude` (wheel offsets of
  :func:`~tnt_drake.vehicle.attitude.wheel_offsets_world`, roll and pitch of
  :func:`~tnt_drake.vehicle.attitude.roll_pitch_signed`, z over the wheels' mean height);
* the exact-arc step of :func:`tnt_drake.vehicle.model._planar_step` (clipped controls
  with zero derivative outside [-1, 1], the sinc series below 1e-2).

The formulas themselves stay defined in those functions; this is their derivative,
checked against the dual-number reference to 1e-11 in ``tests/test_jacobian_kernels.py``.
Everything (the lookup included) is in this one module on purpose: numba's on-disk cache
does not notice a change to a compiled function imported from another module.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tnt_drake.costfield.field import GridField
from tnt_drake.vehicle.params import VehicleParams

_SINC_SERIES_BELOW = 1e-2  # as tnt_drake.vehicle.model (a test checks that they agree)
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def _value_grad_at(table, geo, x, y):
    """(v, dv/dx, dv/dy) of the field at one finite point (order 1 of ``_evaluate``)."""
    lox, loy, hix, hiy = geo[0], geo[1], geo[2], geo[3]
    inv_res, weight = geo[6], geo[7]
    stride, s = int(geo[8]), int(geo[9])
    u = (min(max(x, lox), hix) - lox) * inv_res
    w = (min(max(y, loy), hiy) - loy) * inv_res
    cu = min(math.floor(u), geo[4])
    cw = min(math.floor(w), geo[5])
    tx = u - cu
    ty = w - cw
    i = (int(cw) * stride + int(cu)) * s * s
    if s == 4:
        # along x for each power of t_y (value and d/dt_x), then along t_y
        r0 = ((table[i + 3] * tx + table[i + 2]) * tx + table[i + 1]) * tx + table[i]
        r1 = ((table[i + 7] * tx + table[i + 6]) * tx + table[i + 5]) * tx + table[i + 4]
        r2 = ((table[i + 11] * tx + table[i + 10]) * tx + table[i + 9]) * tx + table[i + 8]
        r3 = ((table[i + 15] * tx + table[i + 14]) * tx + table[i + 13]) * tx + table[i + 12]
        d0 = (3.0 * table[i + 3] * tx + 2.0 * table[i + 2]) * tx + table[i + 1]
        d1 = (3.0 * table[i + 7] * tx + 2.0 * table[i + 6]) * tx + table[i + 5]
        d2 = (3.0 * table[i + 11] * tx + 2.0 * table[i + 10]) * tx + table[i + 9]
        d3 = (3.0 * table[i + 15] * tx + 2.0 * table[i + 14]) * tx + table[i + 13]
        v = ((r3 * ty + r2) * ty + r1) * ty + r0
        dtx = ((d3 * ty + d2) * ty + d1) * ty + d0
        dty = (3.0 * r3 * ty + 2.0 * r2) * ty + r1
    else:  # bilinear
        r0 = table[i + 1] * tx + table[i]
        r1 = table[i + 3] * tx + table[i + 2]
        v = r1 * ty + r0
        dtx = table[i + 3] * ty + table[i + 1]
        dty = r1
    gx = dtx * (inv_res if lox <= x <= hix else 0.0)
    gy = dty * (inv_res if loy <= y <= hiy else 0.0)
    if weight > 0.0:
        bx, ax = max(lox - x, 0.0), max(x - hix, 0.0)
        by, ay = max(loy - y, 0.0), max(y - hiy, 0.0)
        ox, oy = bx + ax, by + ay
        v += weight * (ox * ox + oy * oy)
        gx += 2.0 * weight * (ax - bx)
        gy += 2.0 * weight * (ay - by)
    return v, gx, gy


@njit(**_JIT)
def _field_kernel(table, geo, x, y, v, g):
    for n in range(x.shape[0]):
        if not (math.isfinite(x[n]) and math.isfinite(y[n])):
            v[n] = g[n, 0] = g[n, 1] = math.nan
            continue
        v[n], g[n, 0], g[n, 1] = _value_grad_at(table, geo, x[n], y[n])


@njit(**_JIT)
def _attitude_kernel(table, geo, wheels, track, wheelbase, com, x, y, yaw, zrp, jac):
    h = np.empty(4)
    dh = np.empty((4, 3))  # d h_w / d (x, y, yaw)
    for n in range(x.shape[0]):
        if not (math.isfinite(x[n]) and math.isfinite(y[n]) and math.isfinite(yaw[n])):
            zrp[n, :] = math.nan
            jac[n, :, :] = math.nan
            continue
        c, s = math.cos(yaw[n]), math.sin(yaw[n])
        for k in range(4):
            bx, by = wheels[k, 0], wheels[k, 1]
            ox = c * bx - s * by
            oy = s * bx + c * by
            hv, gx, gy = _value_grad_at(table, geo, x[n] + ox, y[n] + oy)
            h[k] = hv
            dh[k, 0] = gx
            dh[k, 1] = gy
            dh[k, 2] = gx * (-oy) + gy * ox  # d(ox)/dyaw = -oy, d(oy)/dyaw = ox
        # roll_pitch_signed: wheels 1 FL, 2 RL, 3 RR, 4 FR -> h[0..3]
        ra = (h[0] - h[3]) / track
        rb = (h[1] - h[2]) / track
        pa = (h[1] - h[0]) / wheelbase
        pb = (h[2] - h[3]) / wheelbase
        roll = 0.5 * (math.atan(ra) + math.atan(rb))
        pitch = 0.5 * (math.atan(pa) + math.atan(pb))
        cr, cp = math.cos(roll), math.cos(pitch)
        lift = com / (cr * cp)
        zrp[n, 0] = 0.25 * (h[0] + h[1] + h[2] + h[3]) + lift
        zrp[n, 1] = roll
        zrp[n, 2] = pitch
        kra = 0.5 / (track * (1.0 + ra * ra))
        krb = 0.5 / (track * (1.0 + rb * rb))
        kpa = 0.5 / (wheelbase * (1.0 + pa * pa))
        kpb = 0.5 / (wheelbase * (1.0 + pb * pb))
        tr, tp = math.tan(roll), math.tan(pitch)
        for j in range(3):
            dr = kra * (dh[0, j] - dh[3, j]) + krb * (dh[1, j] - dh[2, j])
            dp = kpa * (dh[1, j] - dh[0, j]) + kpb * (dh[2, j] - dh[3, j])
            jac[n, 1, j] = dr
            jac[n, 2, j] = dp
            jac[n, 0, j] = 0.25 * (dh[0, j] + dh[1, j] + dh[2, j] + dh[3, j]) + lift * (tr * dr + tp * dp)


@njit(**_JIT)
def _planar_kernel(vmax, smax, wheelbase, dt, p, u, nxt, a, b):
    half_l = 0.5 * wheelbase
    for n in range(p.shape[0]):
        x, y, yaw, thr, st = p[n, 0], p[n, 1], p[n, 2], u[n, 0], u[n, 1]
        v = min(max(thr, -1.0), 1.0) * vmax
        dv = vmax if -1.0 <= thr <= 1.0 else 0.0  # d v / d throttle
        delta = min(max(st, -1.0), 1.0) * smax
        dd = smax if -1.0 <= st <= 1.0 else 0.0  # d delta / d steering
        t = math.tan(delta)
        wz = v * t / wheelbase
        dwz_thr = dv * t / wheelbase
        dwz_st = v * (1.0 + t * t) * dd / wheelbase
        half = 0.5 * dt * wz
        if abs(half) < _SINC_SERIES_BELOW:
            a2 = half * half
            sinc = 1.0 - a2 / 6.0 + a2 * a2 / 120.0
            dsinc = -half / 3.0 + a2 * half / 30.0
        else:
            sinc = math.sin(half) / half
            dsinc = (half * math.cos(half) - math.sin(half)) / (half * half)
        chord = v * dt * sinc
        # d chord / d (throttle, steering), through v and through half = dt wz / 2
        dch_thr = dt * (dv * sinc + v * dsinc * 0.5 * dt * dwz_thr)
        dch_st = dt * v * dsinc * 0.5 * dt * dwz_st
        heading = yaw + half
        yaw_n = yaw + dt * wz
        ch, sh = math.cos(heading), math.sin(heading)
        cn, sn = math.cos(yaw_n), math.sin(yaw_n)
        c0, s0 = math.cos(yaw), math.sin(yaw)
        nxt[n, 0] = x + chord * ch + half_l * (cn - c0)
        nxt[n, 1] = y + chord * sh + half_l * (sn - s0)
        nxt[n, 2] = yaw_n
        # state Jacobian: yaw enters heading and yaw_n with derivative 1
        a[n, 0, 0] = 1.0
        a[n, 0, 1] = 0.0
        a[n, 0, 2] = -chord * sh + half_l * (-sn + s0)
        a[n, 1, 0] = 0.0
        a[n, 1, 1] = 1.0
        a[n, 1, 2] = chord * ch + half_l * (cn - c0)
        a[n, 2, 0] = 0.0
        a[n, 2, 1] = 0.0
        a[n, 2, 2] = 1.0
        # control Jacobian: heading moves by d half, yaw_n by dt d wz
        for j in range(2):
            dwz = dwz_thr if j == 0 else dwz_st
            dch = dch_thr if j == 0 else dch_st
            dhead = 0.5 * dt * dwz
            dyn = dt * dwz
            b[n, 0, j] = dch * ch - chord * sh * dhead - half_l * sn * dyn
            b[n, 1, j] = dch * sh + chord * ch * dhead + half_l * cn * dyn
            b[n, 2, j] = dyn


def _column(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1)


def field_value_grad(field: GridField, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(v[N], g[N, 2])`` of ``field`` at ``(x[N], y[N])``: :meth:`GridField.value_grad_np`,
    compiled, for finite points; a non-finite coordinate gives NaN (the reference clamps
    +-inf to the table's edge)."""
    xs, ys = _column(x), _column(y)
    v = np.empty(xs.size)
    g = np.empty((xs.size, 2))
    _field_kernel(field.power_table.reshape(-1), field.kernel_constants, xs, ys, v, g)
    return v, g


def attitude_jacobian(field: GridField, params: VehicleParams, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(zrp[N, 3], J[N, 3, 3])`` of the placement on the height ``field`` (rows z, roll, pitch;
    columns x, y, yaw), as ``QuasiStatic6DoF.attitude_from_planar_with_jacobian``."""
    xs, ys, yaws = _column(x), _column(y), _column(yaw)
    zrp = np.empty((xs.size, 3))
    jac = np.empty((xs.size, 3, 3))
    wheels = np.asarray(params.wheel_positions_body, dtype=np.float64).reshape(4, 2)
    _attitude_kernel(field.power_table.reshape(-1), field.kernel_constants, wheels, float(params.track_m),
                     float(params.wheelbase_m), float(params.com_height_m), xs, ys, yaws, zrp, jac)
    return zrp, jac


def planar_step_jacobians(params: VehicleParams, dt: float, xyyaw: np.ndarray, u: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(next[N, 3], A[N, 3, 3], B[N, 3, 2])`` of the planar step, as
    ``KinematicAckermann.planar_step_with_jacobians`` (``xyyaw[N, 3]``, ``u[N, 2]`` finite)."""
    p = np.ascontiguousarray(xyyaw, dtype=np.float64).reshape(-1, 3)
    c = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    nxt, a, b = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 2))
    _planar_kernel(float(params.max_speed_mps), float(params.max_steer_rad), float(params.wheelbase_m), float(dt),
                   p, c, nxt, a, b)
    return nxt, a, b


__all__ = ["attitude_jacobian", "field_value_grad", "planar_step_jacobians"]
