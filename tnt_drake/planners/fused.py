"""A fused MPPI rollout + cost: the 6-DoF (or kinematic) model and the standard cost model
in one compiled (numba) loop.

Why: the reference path (:func:`tnt_drake.planners.mppi.rollout` then
:meth:`~tnt_drake.planners.costs.CostModel.rollout_cost`) issues about 2,000 small torch
calls per MPPI iteration at K = 800, T = 20 and is bound by their dispatch, not by
arithmetic. Here one call walks all samples through the steps, placing the vehicle on the
terrain and charging the running cost as it goes, and adds the terminal cost at the end:
step-major, in short loops over the samples (:func:`_step_samples`) that LLVM vectorises,
with the helpers inlined (one sample at a time, the rollout was a chain of dependent
operations; as calls, the helpers paid reference-count updates of their array arguments).

What it computes is exactly the reference (tests check states to 1e-4 and costs to 1e-5
relative on float32): the planar step of :func:`tnt_drake.vehicle.model._planar_step`, the
quasi-static placement of :func:`tnt_drake.vehicle.model._attitude` (the bicubic height
field's per-cell power-basis table, :func:`tnt_drake.costfield.field.power_basis_table`,
evaluated as in :func:`tnt_drake.costfield.field._evaluate`), the twist of
:meth:`QuasiStatic6DoF.step`, and the terms of :func:`tnt_drake.planners.costs.build_cost_model`.
Arithmetic is float64 inside whatever the tensors' dtype, on the fields' float64 tables;
yaw's sine and cosine are advanced by the angle-addition formulas, the attitude's
arctangents by one rational approximation per angle (both equal to the library functions
to ~1e-15). Inputs must be finite (checked): the hot loop has no NaN branches.

Coverage: :func:`fuse` returns a :class:`FusedRollout` only for a model whose type is
exactly :class:`~tnt_drake.vehicle.model.QuasiStatic6DoF` or
:class:`~tnt_drake.vehicle.model.KinematicAckermann`, a cost model made only of the term
types of :mod:`tnt_drake.planners.costs` (with :class:`~tnt_drake.costfield.GridField`
cost fields and an A* :class:`~tnt_drake.planners.astar.CostToGo`), on CPU; anything else
(the learned TAL / WM-VCT models, custom terms, CUDA) gets None and MPPI keeps the
reference path. Parameters (goal, cost-to-go, maps, the term lists) are checked at every
call and re-packed when they changed, so ``set_goal`` / ``set_map`` need no rebuild.

The per-step kernels (:meth:`FusedRollout.step`, :meth:`FusedRollout.step_cost`) are the
same compiled step and running cost, one step of K samples per call: what a per-step
optimiser such as pytorch_mppi is given in ``benchmarks/bench_mppi.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numba import njit

from tnt_drake.costfield.field import GridField
from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.astar import CostToGo
from tnt_drake.planners.costs import (
    _LENGTH_EPS_M2,
    AttitudeTerm,
    CostModel,
    CostToGoTerm,
    GoalDistanceTerm,
    MapBoundsTerm,
    SmoothnessTerm,
    TerminalDistanceTerm,
    TraversabilityTerm,
)
from tnt_drake.vehicle.dynamics import NU, NX
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

# ---- packed parameters: indices into one float64 vector P --------------------------------
# vehicle / step
_DT, _VMAX, _SMAX, _L, _TRACK, _COM, _SIXDOF = 0, 1, 2, 3, 4, 5, 6
_WB = 7  # 8 entries: wheel body positions (x1, y1, ..., x4, y4)
# height field: lo x, lo y, hi x, hi y, cell max x, cell max y, 1/res, penalty weight, stride, s
_HF = 15
# cost field (same layout)
_CF = 25
# running terms
_TRAV_ON, _LEN_W, _TRAV_W, _LETHAL_ON, _HARD = 35, 36, 37, 38, 39
_LETH_OX, _LETH_OY, _LETH_RES, _LETH_W, _LETH_H = 40, 41, 42, 43, 44
_GOAL_ON, _GOAL_SCALE, _GX, _GY = 45, 46, 47, 48
_ATT_ON, _ATT_SCALE, _SOFT_R, _SOFT_P, _MAX_R, _MAX_P = 49, 50, 51, 52, 53, 54
_SMOOTH_W = 55
_BOUNDS_ON, _BX0, _BX1, _BY0, _BY1 = 56, 57, 58, 59, 60
# terminal terms
_CTG_ON, _CTG_W, _CTG_OX, _CTG_OY, _CTG_RES, _CTG_W_CELLS, _CTG_H_CELLS = 61, 62, 63, 64, 65, 66, 67
_CTG_B0, _CTG_B1, _CTG_B2, _CTG_B3, _CTG_FILL = 68, 69, 70, 71, 72
_TD_ON, _TD_W, _TD_GX, _TD_GY = 73, 74, 75, 76
_BHA, _BHB = 77, 78  # the bounds term's footprint half length and half width
_TRAV_THR_W = 79  # the traversability term's throttle-squared weight
_N_PARAMS = 80
_EPS = _LENGTH_EPS_M2


_EMPTY_FLAT = np.zeros(16)  # stands in for an absent table


# ---- compiled pieces ----------------------------------------------------------------------
# fastmath "contract" only (fused multiply-add): no reassociation, NaN and inf keep their meaning.
_FM = {"contract"}
# The helpers are inlined into the kernels (LLVM's own heuristics left the step and the field
# lookups as calls, each with reference-count updates of its array arguments); numpy's error
# model: no Python zero-division checks (the divisors are validated parameters or provably
# nonzero), as for the kernels themselves.
_KERNEL = {"cache": True, "nogil": True, "fastmath": _FM, "error_model": "numpy"}
_INLINE = {**_KERNEL, "forceinline": True}
# rows of the rollout kernel's per-sample work array
(_WX, _WY, _WYAW, _WC, _WS, _WPX, _WPY, _WPYAW, _WPC, _WPS, _WV, _WWZ, _WFAR, _WZ, _WRN, _WPN, _WD, _WROLL, _WPITCH,
 _WTOTAL, _WH) = range(21)
_N_WORK = _WH + 4


@njit(**_INLINE)
def _geometry(p, o):
    """The field geometry packed at ``p[o:]``, as a tuple (read once before a loop of lookups:
    a store in the loop would otherwise make LLVM reload every entry at every lookup)."""
    return p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4], p[o + 5], p[o + 6], p[o + 7], int(p[o + 8]), int(p[o + 9])


@njit(**_INLINE)
def _field_value(table, p, o, x, y):
    """:func:`_field_at` with the geometry packed at ``p[o:]``."""
    return _field_at(table, _geometry(p, o), x, y)


@njit(**_INLINE)
def _field_at(table, geometry, x, y):
    """:func:`tnt_drake.costfield.field._evaluate` at one point, order 0 (``geometry`` from :func:`_geometry`).

    ``table`` is the field's own float64 per-cell power-basis table [cells, s * s] (s = 4
    bicubic, 2 bilinear), flattened (float64 even for float32 rollouts: converting float32
    table entries made the lookup 2x slower).
    """
    lox, loy, hix, hiy, cmx, cmy, inv_res, weight, stride, s = geometry
    # inputs are finite (FusedRollout checks), so no NaN branches
    u = (min(max(x, lox), hix) - lox) * inv_res
    w = (min(max(y, loy), hiy) - loy) * inv_res
    cu = min(math.floor(u), cmx)
    cw = min(math.floor(w), cmy)
    tx = u - cu
    ty = w - cw
    # (flat indexing: a row view here would cost a reference-count update per lookup)
    i = (int(cw) * stride + int(cu)) * s * s
    if s == 4:  # Horner in t_x for each power of t_y, then in t_y (the order of _evaluate)
        r0 = ((table[i + 3] * tx + table[i + 2]) * tx + table[i + 1]) * tx + table[i]
        r1 = ((table[i + 7] * tx + table[i + 6]) * tx + table[i + 5]) * tx + table[i + 4]
        r2 = ((table[i + 11] * tx + table[i + 10]) * tx + table[i + 9]) * tx + table[i + 8]
        r3 = ((table[i + 15] * tx + table[i + 14]) * tx + table[i + 13]) * tx + table[i + 12]
        v = ((r3 * ty + r2) * ty + r1) * ty + r0
    else:
        v = (table[i + 3] * tx + table[i + 2]) * ty + (table[i + 1] * tx + table[i])
    if weight > 0.0:
        ox = max(lox - x, 0.0) + max(x - hix, 0.0)
        oy = max(loy - y, 0.0) + max(y - hiy, 0.0)
        v += weight * (ox * ox + oy * oy)
    return v


@njit(**_INLINE)
def _atan(x):
    """arctan(x) to 2e-16 (Cephes' atan: range reduction, rational approximation); about half
    the time of the library call here, on the critical path of every step."""
    sgn = 1.0
    if x < 0.0:
        sgn = -1.0
        x = -x
    if x > 2.41421356237309504880:  # tan(3 pi / 8)
        y, more, x = 0.5 * math.pi, 6.123233995736765886130e-17, -1.0 / x
    elif x > 0.66:
        y, more, x = 0.25 * math.pi, 3.061616997868382943065e-17, (x - 1.0) / (x + 1.0)
    else:
        y, more = 0.0, 0.0
    z = x * x
    num = ((((-8.750608600031904122785e-1 * z - 1.615753718733365076637e1) * z - 7.500855792314704667340e1) * z
            - 1.228866684490136173410e2) * z - 6.485021904942025371773e1)
    den = (((((z + 2.485846490142306297962e1) * z + 1.650270098316988542046e2) * z + 4.328810604912902668951e2) * z
            + 4.853903996359136964868e2) * z + 1.945506571482613964425e2)
    return sgn * (y + (x + x * z * num / den) + more)


_TAYLOR_BELOW = 0.8  # |angle| below which _sinc_cos's series are exact to < 1e-17


@njit(**_INLINE)
def _sinc_cos(a):
    """(sin(a) / a, cos(a)) by their Taylor series to a^16 (both errors < 3e-18 for |a| <= 0.8),
    the library functions beyond (steering angles and half turns are well inside)."""
    if abs(a) > _TAYLOR_BELOW:
        return math.sin(a) / a, math.cos(a)
    return _sinc_cos_series(a)


@njit(**_INLINE)
def _sinc_cos_series(a):
    """:func:`_sinc_cos`'s series alone (for |a| <= _TAYLOR_BELOW), without a branch: a loop of
    these over the samples is vectorised (with the library call in it, LLVM vectorises it too,
    calling the library for every sample)."""
    z = a * a
    sc = 1.0 + z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040 + z * (1.0 / 362880 + z * (
        -1.0 / 39916800 + z * (1.0 / 6227020800 + z * (-1.0 / 1307674368000 + z / 355687428096000)))))))
    co = 1.0 + z * (-0.5 + z * (1.0 / 24 + z * (-1.0 / 720 + z * (1.0 / 40320 + z * (
        -1.0 / 3628800 + z * (1.0 / 479001600 + z * (-1.0 / 87178291200 + z / 20922789888000)))))))
    return sc, co


@njit(**_INLINE)
def _sum_atan(a, b, exact):
    """atan(a) + atan(b) = atan2(a + b, 1 - a b) exactly (both angles in (-pi/2, pi/2)); also
    returns the cosine of the sum, (1 - a b) / sqrt((1 + a^2)(1 + b^2)), and 1 - a b.

    ``exact`` False: the arctangent of (a + b) / (1 - a b) whatever the sign of 1 - a b
    (right only where it is > 0, which the caller checks), without the library's atan2.
    """
    n = a + b
    d = 1.0 - a * b
    ang = _atan(n / d) if d > 0.0 or not exact else math.atan2(n, d)
    return ang, d / math.sqrt(d * d + n * n), d


@njit(**_INLINE)
def _planar(p, x, y, yaw, cy, sy, thr, st, exact):
    """The planar step from (x, y, yaw) with (cy, sy) = (cos, sin)(yaw).

    Returns (x', y', yaw', v, wz, cos yaw', sin yaw', the larger of |steering angle| and
    |half turn|). ``exact`` False: the sine and cosine series whatever the angles (right
    only where that last value is <= _TAYLOR_BELOW, which the caller checks).
    """
    dt = p[_DT]
    lw = p[_L]
    v = min(max(thr, -1.0), 1.0) * p[_VMAX]
    delta = min(max(st, -1.0), 1.0) * p[_SMAX]
    sd, cd = _sinc_cos(delta) if exact else _sinc_cos_series(delta)
    wz = v * (delta * sd / cd) / lw  # tan(delta) = delta sinc(delta) / cos(delta)
    a = 0.5 * dt * wz  # half turn
    # the model's sinc (its own series below 1e-2 agrees to 2e-17)
    sinc, ca = _sinc_cos(a) if exact else _sinc_cos_series(a)
    sa = a * sinc
    chord = v * dt * sinc
    ch = cy * ca - sy * sa  # cos(yaw + a)
    sh = sy * ca + cy * sa
    c2 = ca * ca - sa * sa  # cos(2a)
    s2 = 2.0 * sa * ca
    cn = cy * c2 - sy * s2  # cos(yaw + 2a) = cos(yaw')
    sn = sy * c2 + cy * s2
    half_l = 0.5 * lw
    xn = x + chord * ch + half_l * (cn - cy)
    yn = y + chord * sh + half_l * (sn - sy)
    return xn, yn, yaw + dt * wz, v, wz, cn, sn, max(abs(delta), abs(a))


@njit(**_INLINE)
def _body_to_world(x, y, c, s, bx, by):
    """The world (x, y) of the body point (bx, by) of the vehicle at (x, y) with (c, s) = (cos, sin)(yaw)."""
    return x + c * bx - s * by, y + s * bx + c * by


@njit(**_INLINE)
def _wheel_height(p, htable, x, y, c, s, w):
    """The terrain height under wheel ``w`` (0..3) of the vehicle at (x, y) with (c, s) = (cos, sin)(yaw)."""
    xw, yw = _body_to_world(x, y, c, s, p[_WB + 2 * w], p[_WB + 2 * w + 1])
    return _field_value(htable, p, _HF, xw, yw)


@njit(**_INLINE)
def _pose(p, h1, h2, h3, h4, exact):
    """(z, roll, pitch) of the vehicle on the wheel heights h1..h4, and the smaller of the two
    1 - a b of :func:`_sum_atan` (``exact`` False: right only where that is > 0)."""
    # roll = (atan a + atan b) / 2 (roll_pitch_signed): one arctangent per angle, and
    # cos(roll) = sqrt((1 + cos 2 roll) / 2) (|roll| < pi / 2) instead of a cosine.
    track = p[_TRACK]
    lw = p[_L]
    r2, cr2, dr = _sum_atan((h1 - h4) / track, (h2 - h3) / track, exact)
    p2, cp2, dp = _sum_atan((h2 - h1) / lw, (h3 - h4) / lw, exact)
    roll = 0.5 * r2
    pitch = 0.5 * p2
    cos_r = math.sqrt(0.5 * (1.0 + cr2))
    cos_p = math.sqrt(0.5 * (1.0 + cp2))
    z = 0.25 * (h1 + h2 + h3 + h4) + p[_COM] / (cos_r * cos_p)
    return z, roll, pitch, min(dr, dp)


@njit(**_INLINE)
def _step(p, htable, x, y, yaw, cy, sy, roll_prev, pitch_prev, thr, st):
    """One model step (:func:`_planar`, then :func:`_wheel_height` and :func:`_pose` on the 6-DoF model).

    Returns (x', y', z', roll', pitch', yaw', v, wz, wx, wy, cos yaw', sin yaw').
    """
    xn, yn, yawn, v, wz, cn, sn, _ = _planar(p, x, y, yaw, cy, sy, thr, st, True)
    if p[_SIXDOF] == 0.0:
        return xn, yn, 0.0, 0.0, 0.0, yawn, v, wz, 0.0, 0.0, cn, sn
    z, roll, pitch, _ = _pose(p, _wheel_height(p, htable, xn, yn, cn, sn, 0), _wheel_height(p, htable, xn, yn, cn, sn, 1),
                              _wheel_height(p, htable, xn, yn, cn, sn, 2), _wheel_height(p, htable, xn, yn, cn, sn, 3),
                              True)
    inv_dt = 1.0 / p[_DT]
    return xn, yn, z, roll, pitch, yawn, v, wz, (roll - roll_prev) * inv_dt, (pitch - pitch_prev) * inv_dt, cn, sn


@njit(**_INLINE)
def _running(p, ctable, lethal, px, py, x, y, roll, pitch, cyaw, syaw, u0, u1, up0, up1):
    """Running cost of the step (px, py) -> (x, y, roll, pitch, yaw) under u after u_prev
    (the yaw as its cosine and sine)."""
    c = 0.0
    hard = p[_HARD]
    if p[_TRAV_ON] > 0.0:
        dx = x - px
        dy = y - py
        ds = math.sqrt(dx * dx + dy * dy + _EPS)
        c += ds * (p[_LEN_W] + (p[_TRAV_W] + p[_TRAV_THR_W] * u0 * u0) * _field_value(ctable, p, _CF, x, y))
        if p[_LETHAL_ON] > 0.0:
            col = math.floor((x - p[_LETH_OX]) / p[_LETH_RES])
            row = math.floor((y - p[_LETH_OY]) / p[_LETH_RES])
            wc, hc = p[_LETH_W], p[_LETH_H]
            if col >= 0 and col < wc and row >= 0 and row < hc:
                idx = int(row * wc + col)
            else:
                idx = int(wc * hc)
            if lethal[idx]:
                c += hard
    if p[_GOAL_ON] > 0.0:
        gx = x - p[_GX]
        gy = y - p[_GY]
        c += p[_GOAL_SCALE] * math.sqrt(gx * gx + gy * gy + _EPS)
    if p[_ATT_ON] > 0.0:
        ar = abs(roll)
        ap = abs(pitch)
        er = max(ar - p[_SOFT_R], 0.0)
        ep = max(ap - p[_SOFT_P], 0.0)
        c += p[_ATT_SCALE] * (er * er + ep * ep)
        if ar > p[_MAX_R] or ap > p[_MAX_P]:
            c += hard
    d0 = u0 - up0
    d1 = u1 - up1
    c += p[_SMOOTH_W] * (d0 * d0 + d1 * d1)
    if p[_BOUNDS_ON] > 0.0:
        ac, as_ = abs(cyaw), abs(syaw)
        ex = p[_BHA] * ac + p[_BHB] * as_
        ey = p[_BHA] * as_ + p[_BHB] * ac
        if not (x - ex >= p[_BX0] and x + ex <= p[_BX1] and y - ey >= p[_BY0] and y + ey <= p[_BY1]):
            c += hard
    return c


@njit(**_INLINE)
def _terminal(p, ctg, x, y):
    c = 0.0
    if p[_CTG_ON] > 0.0:
        w, h = int(p[_CTG_W_CELLS]), int(p[_CTG_H_CELLS])
        res = p[_CTG_RES]
        col = min(max((x - p[_CTG_OX]) / res - 0.5, 0.0), w - 1.0)
        row = min(max((y - p[_CTG_OY]) / res - 0.5, 0.0), h - 1.0)
        j0 = int(min(math.floor(col), max(w - 2, 0)))
        i0 = int(min(math.floor(row), max(h - 2, 0)))
        fc = col - j0
        fr = row - i0
        j1 = min(j0 + 1, w - 1)
        i1 = min(i0 + 1, h - 1)
        val = ((1.0 - fr) * ((1.0 - fc) * ctg[i0 * w + j0] + fc * ctg[i0 * w + j1])
               + fr * ((1.0 - fc) * ctg[i1 * w + j0] + fc * ctg[i1 * w + j1]))
        if not (x >= p[_CTG_B0] and x < p[_CTG_B1] and y >= p[_CTG_B2] and y < p[_CTG_B3]):
            val = p[_CTG_FILL]
        c += p[_CTG_W] * val
    if p[_TD_ON] > 0.0:
        dx = x - p[_TD_GX]
        dy = y - p[_TD_GY]
        c += p[_TD_W] * math.sqrt(dx * dx + dy * dy + _EPS)
    return c


@njit(cache=True, nogil=True, forceinline=True)
def _put(states, k, t, x, y, z, roll, pitch, yaw, vx, vy, wx, wy, wz):
    """states[k, t] = the 12-state (indexed element by element: no view, no reference count)."""
    states[k, t, 0] = x
    states[k, t, 1] = y
    states[k, t, 2] = z
    states[k, t, 3] = roll
    states[k, t, 4] = pitch
    states[k, t, 5] = yaw
    states[k, t, 6] = vx
    states[k, t, 7] = vy
    states[k, t, 8] = 0.0
    states[k, t, 9] = wx
    states[k, t, 10] = wy
    states[k, t, 11] = wz


@njit(**_INLINE)
def _step_samples(p, htable, w, controls, t):
    """:func:`_step` of every sample (the work rows of :func:`_rollout_cost_kernel`) under
    ``controls[:, t]``, in short branch-free loops over the samples that LLVM vectorises (the
    planar step, each wheel's height, the attitude), where one sample's step at a time is one
    long chain of dependent operations. The rare samples outside the series' range
    (|steering angle| or |half turn| > 0.8 rad) or past a quarter turn of 2 roll / 2 pitch
    are recomputed exactly after each loop: every sample gets :func:`_step`'s numbers.
    The previous pose is left in the P rows; the new roll and pitch in RN, PN (0 planar).
    """
    k_n = w.shape[1]
    sixdof = p[_SIXDOF] != 0.0
    hgeom = _geometry(p, _HF)
    w[_WPX : _WPS + 1] = w[_WX : _WS + 1]  # the step's start (rows in the same order)
    for k in range(k_n):  # (few memory streams per loop: LLVM vectorises it)
        xn, yn, yawn, v, wz, cn, sn, far = _planar(p, w[_WPX, k], w[_WPY, k], w[_WPYAW, k], w[_WPC, k], w[_WPS, k],
                                                   controls[k, t, 0], controls[k, t, 1], False)
        w[_WX, k], w[_WY, k], w[_WYAW, k], w[_WV, k], w[_WWZ, k], w[_WC, k], w[_WS, k] = xn, yn, yawn, v, wz, cn, sn
        w[_WFAR, k] = far
    if w[_WFAR].max() > _TAYLOR_BELOW:
        for k in range(k_n):
            if w[_WFAR, k] > _TAYLOR_BELOW:
                xn, yn, yawn, v, wz, cn, sn, _ = _planar(p, w[_WPX, k], w[_WPY, k], w[_WPYAW, k], w[_WPC, k],
                                                         w[_WPS, k], controls[k, t, 0], controls[k, t, 1], True)
                w[_WX, k], w[_WY, k], w[_WYAW, k], w[_WV, k], w[_WWZ, k], w[_WC, k], w[_WS, k] = (
                    xn, yn, yawn, v, wz, cn, sn)
    if sixdof:
        for i in range(4):  # (_wheel_height, the geometry read before the loop)
            bx, by = p[_WB + 2 * i], p[_WB + 2 * i + 1]
            for k in range(k_n):
                xw, yw = _body_to_world(w[_WX, k], w[_WY, k], w[_WC, k], w[_WS, k], bx, by)
                w[_WH + i, k] = _field_at(htable, hgeom, xw, yw)
        n_steep = 0
        for k in range(k_n):
            z, rn, pn, d = _pose(p, w[_WH, k], w[_WH + 1, k], w[_WH + 2, k], w[_WH + 3, k], False)
            w[_WZ, k], w[_WRN, k], w[_WPN, k], w[_WD, k] = z, rn, pn, d
            n_steep += d <= 0.0
        if n_steep > 0:
            for k in range(k_n):
                if w[_WD, k] <= 0.0:
                    z, rn, pn, _ = _pose(p, w[_WH, k], w[_WH + 1, k], w[_WH + 2, k], w[_WH + 3, k], True)
                    w[_WZ, k], w[_WRN, k], w[_WPN, k] = z, rn, pn


@njit(**_KERNEL)
def _rollout_cost_kernel(p, htable, ctable, lethal, ctg, state0, controls, u_prev, states, costs):
    """states[K, T+1, 12] and costs[K] (running + terminal) of controls[K, T, 2] from state0[12].

    Step by step over all K samples (:func:`_step_samples`, then the running cost), where one
    sample's whole rollout at a time was one long chain of dependent operations. Every
    sample sees the operations of :func:`_step` and :func:`_running` in their order, so the
    numbers are those of the per-step kernels.
    """
    k_n, t_n = controls.shape[0], controls.shape[1]
    half_l = 0.5 * p[_L]
    inv_dt = 1.0 / p[_DT]
    sixdof = p[_SIXDOF] != 0.0
    x0, y0, yaw0 = state0[0], state0[1], state0[5]
    cy0, sy0 = math.cos(yaw0), math.sin(yaw0)
    # per-sample quantities, one row each (float64 whatever the tensors' dtype)
    w = np.zeros((_N_WORK, k_n))
    for k in range(k_n):
        for j in range(NX):
            states[k, 0, j] = state0[j]
        w[_WX, k], w[_WY, k], w[_WYAW, k], w[_WC, k], w[_WS, k] = x0, y0, yaw0, cy0, sy0
        w[_WROLL, k], w[_WPITCH, k] = state0[3], state0[4]
    for t in range(t_n):
        _step_samples(p, htable, w, controls, t)
        for k in range(k_n):
            xn, yn, rn, pn = w[_WX, k], w[_WY, k], w[_WRN, k], w[_WPN, k]
            u0 = controls[k, t, 0]
            u1 = controls[k, t, 1]
            if t == 0:
                up0, up1 = u_prev[0], u_prev[1]
            else:
                up0, up1 = controls[k, t - 1, 0], controls[k, t - 1, 1]
            w[_WTOTAL, k] += _running(p, ctable, lethal, w[_WPX, k], w[_WPY, k], xn, yn, rn, pn, w[_WC, k], w[_WS, k],
                                      u0, u1, up0, up1)
            if sixdof:
                wx, wy = (rn - w[_WROLL, k]) * inv_dt, (pn - w[_WPITCH, k]) * inv_dt
            else:
                wx, wy = 0.0, 0.0
            wz = w[_WWZ, k]
            _put(states, k, t + 1, xn, yn, w[_WZ, k], rn, pn, w[_WYAW, k], w[_WV, k], wz * half_l, wx, wy, wz)
            w[_WROLL, k], w[_WPITCH, k] = rn, pn
    for k in range(k_n):
        costs[k] = w[_WTOTAL, k] + _terminal(p, ctg, w[_WX, k], w[_WY, k])


@njit(**_KERNEL)
def _step_kernel(p, htable, state, u, out):
    """One step of K samples: state[K, 12], u[K, 2] -> out[K, 1, 12] (:func:`_step_samples`)."""
    k_n = state.shape[0]
    half_l = 0.5 * p[_L]
    inv_dt = 1.0 / p[_DT]
    sixdof = p[_SIXDOF] != 0.0
    w = np.zeros((_N_WORK, k_n))
    for k in range(k_n):
        yaw = state[k, 5]
        w[_WX, k], w[_WY, k], w[_WYAW, k], w[_WC, k], w[_WS, k] = state[k, 0], state[k, 1], yaw, math.cos(yaw), math.sin(yaw)
    _step_samples(p, htable, w, u.reshape((k_n, 1, NU)), 0)
    for k in range(k_n):
        rn, pn = w[_WRN, k], w[_WPN, k]
        if sixdof:
            wx, wy = (rn - state[k, 3]) * inv_dt, (pn - state[k, 4]) * inv_dt
        else:
            wx, wy = 0.0, 0.0
        wz = w[_WWZ, k]
        _put(out, k, 0, w[_WX, k], w[_WY, k], w[_WZ, k], rn, pn, w[_WYAW, k], w[_WV, k], wz * half_l, wx, wy, wz)


@njit(**_KERNEL)
def _step_cost_kernel(p, ctable, lethal, prev, cur, u, u_prev, out):
    """Running cost of one step of K samples -> out[K]."""
    for k in range(cur.shape[0]):
        out[k] = _running(p, ctable, lethal, prev[k, 0], prev[k, 1], cur[k, 0], cur[k, 1], cur[k, 3], cur[k, 4],
                          math.cos(cur[k, 5]), math.sin(cur[k, 5]), u[k, 0], u[k, 1], u_prev[k, 0], u_prev[k, 1])


@njit(**_KERNEL)
def _terminal_kernel(p, ctg, state, out):
    for k in range(state.shape[0]):
        out[k] = _terminal(p, ctg, state[k, 0], state[k, 1])


@njit(cache=True, nogil=True, fastmath=_FM)
def _pure_pursuit_kernel(p, pts, ahead, window, ds, speed, slow_radius, x0, y0, yaw0, controls, poses):
    """:meth:`tnt_drake.planners.guidance.PathGuide.pure_pursuit` with the planar model step:
    B look-aheads ``ahead[B]`` (in path points), controls[B, T, 2] and poses[B, T+1, 3] out."""
    b_n, t_n = controls.shape[0], controls.shape[1]
    n = pts.shape[0]
    last = n - 1
    lw = p[_L]
    smax = p[_SMAX]
    start = 0  # the nearest path point to the start (the first of equals, as argmin)
    best = np.inf
    for i in range(n):
        dx = pts[i, 0] - x0
        dy = pts[i, 1] - y0
        d2 = dx * dx + dy * dy
        if d2 < best:
            best = d2
            start = i
    for b in range(b_n):
        x, y, yaw = x0, y0, yaw0
        poses[b, 0, 0], poses[b, 0, 1], poses[b, 0, 2] = x, y, yaw
        idx = start
        for t in range(t_n):
            lo = idx
            best = np.inf
            for j in range(window):  # the nearest point in the window ahead of the last one
                c_ = min(lo + j, last)
                dx = pts[c_, 0] - x
                dy = pts[c_, 1] - y
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
                    idx = c_
            ti = min(idx + ahead[b], last)
            c = math.cos(yaw)
            s = math.sin(yaw)
            d0 = pts[ti, 0] - x  # from the body centre, as the one law (vehicle.pure_pursuit)
            d1 = pts[ti, 1] - y
            dist = max(math.sqrt(d0 * d0 + d1 * d1), 1e-3)
            sin_a = (c * d1 - s * d0) / dist
            cos_a = (c * d0 + s * d1) / dist
            delta = math.atan2(2.0 * lw * sin_a, dist)
            ex = pts[idx, 0] - x
            ey = pts[idx, 1] - y
            remaining = (last - idx) * ds + math.sqrt(ex * ex + ey * ey)
            ramp = min(max(remaining / slow_radius, 0.0), 1.0)
            thr = speed * ramp * max(cos_a, 0.3)
            st = min(max(delta / smax, -1.0), 1.0)
            controls[b, t, 0] = thr
            controls[b, t, 1] = st
            xn, yn, _, _, _, yawn, _, _, _, _, _, _ = _step(p, _EMPTY_FLAT, x, y, yaw, c, s, 0.0, 0.0, thr, st)
            x, y, yaw = xn, yn, yawn
            poses[b, t + 1, 0], poses[b, t + 1, 1], poses[b, t + 1, 2] = x, y, yaw


# ---- packing ------------------------------------------------------------------------------
_EMPTY_MASK = np.zeros(1, dtype=np.bool_)


def _pack_field(p: np.ndarray, o: int, fld: GridField) -> np.ndarray:
    """Packs the field's lookup constants into ``p[o:o + 10]``; returns its float64 table, flat (a view)."""
    p[o : o + 10] = fld.kernel_constants
    return fld.power_table.reshape(-1)


class NotFusable(Exception):
    """Raised inside :func:`fuse` with the reason a (model, cost) pair is not covered."""


class FusedRollout:
    """The compiled rollout + cost of one (model, cost model) pair; see the module docstring.

    Build it with :func:`fuse` (which checks coverage); every method takes and returns
    CPU torch tensors of the caller's dtype.
    """

    def __init__(self, dynamics: Any, cost: CostModel) -> None:
        self.dynamics = dynamics
        self.cost = cost
        self._cache_key: list[Any] | None = None
        self._packed: tuple[np.ndarray, ...] = ()
        try:
            self._pack()  # raises NotFusable for anything not covered
        except InvalidInputError:
            pass  # covered, but not ready yet (no goal set): the call will say so

    def _key(self) -> list[Any]:
        """Everything :meth:`_pack` reads that can change after construction (goals, maps,
        cost-to-go, the term lists): compared by identity or value at every call."""
        dyn, cost = self.dynamics, self.cost
        key: list[Any] = [dyn.dt, dyn.params, getattr(dyn, "_field", None), len(cost.running),
                          len(cost.terminal_terms)]
        for term in (*cost.running, *cost.terminal_terms):
            key.append(term)
            key.extend(vars(term).values())
        return key

    def pack(self) -> tuple[np.ndarray, ...]:
        """The current parameters and tables: (P, height table, cost table, lethal mask, ctg table),
        re-packed only when something in :meth:`_key` changed (a per-step caller makes T + 1
        calls per iteration)."""
        key = self._key()
        old = self._cache_key
        if old is not None and len(old) == len(key) and all(a is b or (type(a) is float and a == b)
                                                            for a, b in zip(old, key, strict=True)):
            return self._packed
        packed = self._pack()
        self._cache_key, self._packed = key, packed
        return packed

    def _pack(self) -> tuple[np.ndarray, ...]:
        dyn, cost = self.dynamics, self.cost
        if type(dyn) not in (QuasiStatic6DoF, KinematicAckermann):
            raise NotFusable(f"dynamics {type(dyn).__name__} (only QuasiStatic6DoF and KinematicAckermann are fused)")
        p = np.zeros(_N_PARAMS)
        prm = dyn.params
        p[[_DT, _VMAX, _SMAX, _L, _TRACK, _COM]] = [dyn.dt, prm.max_speed_mps, prm.max_steer_rad, prm.wheelbase_m,
                                                     prm.track_m, prm.com_height_m]
        p[_WB : _WB + 8] = np.asarray(prm.wheel_positions_body, dtype=np.float64).reshape(8)
        htable = _EMPTY_FLAT
        if type(dyn) is QuasiStatic6DoF:
            p[_SIXDOF] = 1.0
            fld = dyn.field
            if type(fld) is not GridField:
                raise NotFusable(f"height field of type {type(fld).__name__}")
            htable = _pack_field(p, _HF, fld)
        ctable, lethal, ctg = _EMPTY_FLAT, _EMPTY_MASK, _EMPTY_FLAT
        seen: set[type] = set()
        for term in cost.running:
            kind = type(term)
            if kind in seen:
                raise NotFusable(f"two running terms of type {kind.__name__}")
            seen.add(kind)
            if kind is TraversabilityTerm:
                if type(term.field) is not GridField:
                    raise NotFusable(f"cost field of type {type(term.field).__name__}")
                p[_TRAV_ON], p[_LEN_W], p[_TRAV_W] = 1.0, term.length_per_m, term.trav_per_m
                p[_TRAV_THR_W] = term.trav_throttle_per_m
                ctable = _pack_field(p, _CF, term.field)
                if term.lethal is not None:
                    m = term.lethal
                    p[_LETHAL_ON] = 1.0
                    p[[_LETH_OX, _LETH_OY, _LETH_RES, _LETH_W, _LETH_H]] = [m.ox, m.oy, m.res, m.w, m.h]
                    if m.flat.device.type != "cpu":
                        raise NotFusable("lethal mask not on the CPU")
                    lethal = m.flat.numpy()
                p[_HARD] = term.hard_penalty  # one hard penalty for every term (checked below)
            elif kind is GoalDistanceTerm:
                p[[_GOAL_ON, _GOAL_SCALE, _GX, _GY]] = [1.0, term.scale, term.gx, term.gy]
            elif kind is AttitudeTerm:
                p[[_ATT_ON, _ATT_SCALE, _SOFT_R, _SOFT_P, _MAX_R, _MAX_P]] = [
                    1.0, term.scale, term.soft_roll, term.soft_pitch, term.max_roll, term.max_pitch]
            elif kind is SmoothnessTerm:
                p[_SMOOTH_W] = term.weight
            elif kind is MapBoundsTerm:
                p[[_BOUNDS_ON, _BX0, _BX1, _BY0, _BY1, _BHA, _BHB]] = [
                    1.0, term.x0, term.x1, term.y0, term.y1, term.half_length_m, term.half_width_m]
            else:
                raise NotFusable(f"running term {kind.__name__}")
        hards = {float(t.hard_penalty) for t in cost.running if hasattr(t, "hard_penalty")}
        if len(hards) > 1:
            raise NotFusable(f"running terms with different hard penalties {sorted(hards)}")
        if hards:
            p[_HARD] = hards.pop()
        seen = set()
        for term in cost.terminal_terms:
            kind = type(term)
            if kind in seen:
                raise NotFusable(f"two terminal terms of type {kind.__name__}")
            seen.add(kind)
            if kind is CostToGoTerm:
                ctgo = term.lookup
                if ctgo is None:  # the reference's error, at call time
                    raise InvalidInputError("the cost-to-go term has no value function yet: call set_goal(goal_xy) "
                                            "first")
                if type(ctgo) is not CostToGo:
                    raise NotFusable(f"cost-to-go of type {type(ctgo).__name__}")
                h, w = ctgo.shape
                p[[_CTG_ON, _CTG_W, _CTG_OX, _CTG_OY, _CTG_RES, _CTG_W_CELLS, _CTG_H_CELLS]] = [
                    1.0, term.weight, ctgo.origin_xy[0], ctgo.origin_xy[1], ctgo.resolution_m, w, h]
                p[[_CTG_B0, _CTG_B1, _CTG_B2, _CTG_B3, _CTG_FILL]] = [*ctgo.bounds_xy, ctgo.fill_value]
                ctg = _ctg_table(ctgo)
            elif kind is TerminalDistanceTerm:
                p[[_TD_ON, _TD_W, _TD_GX, _TD_GY]] = [1.0, term.weight, term.gx, term.gy]
            else:
                raise NotFusable(f"terminal term {kind.__name__}")
        return p, htable, ctable, lethal, ctg

    # ---- whole rollout ------------------------------------------------------------------
    def rollout_cost(self, state0: torch.Tensor, controls: torch.Tensor, u_prev: torch.Tensor,
                     states_out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``state0[12]``, ``controls[K, T, 2]``, ``u_prev[2]`` -> (``states[K, T+1, 12]``, ``cost[K]``).

        Equal to ``rollout(model, state0, controls)`` and ``cost.rollout_cost(states, controls,
        u_prev)``. ``states_out`` (contiguous, the controls' dtype) is filled in place if given.
        """
        p, htable, ctable, lethal, ctg = self.pack()
        k, t, _ = controls.shape
        if states_out is None:
            states_out = torch.empty(k, t + 1, NX, dtype=controls.dtype)
        costs = torch.empty(k, dtype=controls.dtype)
        dt = controls.dtype
        args = (_np(state0.reshape(NX).to(dt)), _np(controls), _np(u_prev.reshape(NU).to(dt)))
        _check_finite(*args)
        _rollout_cost_kernel(p, htable, ctable, lethal, ctg, *args, states_out.numpy(), costs.numpy())
        return states_out, costs

    # ---- one step at a time (the per-step peer's API) -------------------------------------
    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``state[K, 12]``, ``u[K, 2]`` -> ``[K, 12]``: the model's ``step``, compiled."""
        p, htable = self.pack()[:2]
        out = torch.empty(state.shape[0], NX, dtype=state.dtype)
        args = (_np(state), _np(u.to(state.dtype)))
        _check_finite(*args)
        _step_kernel(p, htable, *args, out.numpy().reshape(-1, 1, NX))
        return out

    def step_cost(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """Running cost of ``prev[K, 12] -> cur[K, 12]`` under ``u[K, 2]`` after ``u_prev[K, 2]`` -> ``[K]``."""
        p, _, ctable, lethal, _ = self.pack()
        out = torch.empty(cur.shape[0], dtype=cur.dtype)
        args = (_np(prev), _np(cur), _np(u.to(cur.dtype)), _np(u_prev.to(cur.dtype).expand_as(u)))
        _check_finite(*args)
        _step_cost_kernel(p, ctable, lethal, *args, out.numpy())
        return out

    def terminal_cost(self, state: torch.Tensor) -> torch.Tensor:
        """Terminal cost of ``state[K, 12]`` -> ``[K]``."""
        p, *_, ctg = self.pack()
        out = torch.empty(state.shape[0], dtype=state.dtype)
        args = (_np(state),)
        _check_finite(*args)
        _terminal_kernel(p, ctg, *args, out.numpy())
        return out


@njit(cache=True, nogil=True)
def _all_finite(a):
    for v in a:
        if not math.isfinite(v):
            return False
    return True


def _check_finite(*arrays: np.ndarray) -> None:
    """The kernels assume finite inputs (no NaN branches in the hot loop); MPPI's are (a
    validated state, clamped samples), anything else is refused here."""
    for a in arrays:
        if not _all_finite(a.reshape(-1)):
            raise InvalidInputError("the fused rollout needs finite states and controls")


def _np(t: torch.Tensor) -> np.ndarray:
    """A numpy view (or contiguous copy) of a CPU tensor."""
    return t.detach().contiguous().numpy()


def _ctg_table(ctgo: CostToGo) -> np.ndarray:
    """The cost-to-go's lookup table (inf filled), float64 flat, cached on the object."""
    table = ctgo._tables.get("fused")
    if table is None:
        table = np.where(np.isfinite(ctgo.values), ctgo.values, ctgo.fill_value).astype(np.float64).ravel()
        ctgo._tables["fused"] = table
    return table


def fuse(dynamics: Any, cost: Any, device: torch.device | str = "cpu") -> FusedRollout | None:
    """The fused rollout + cost of ``dynamics`` and ``cost``, or None where it is not covered
    (see the module docstring: other models, custom terms, a non-CPU device)."""
    if torch.device(device).type != "cpu" or not isinstance(cost, CostModel):
        return None
    try:
        return FusedRollout(dynamics, cost)
    except NotFusable:
        return None


def why_not_fused(dynamics: Any, cost: Any) -> str | None:
    """The reason :func:`fuse` returns None for a CPU pair, or None when it fuses."""
    if not isinstance(cost, CostModel):
        return f"cost model of type {type(cost).__name__}"
    try:
        FusedRollout(dynamics, cost)
    except NotFusable as exc:
        return str(exc)
    return None


def pure_pursuit(dynamics: Any, pts: np.ndarray, ahead: np.ndarray, window: int, ds: float, speed: float,
                 slow_radius_m: float, x0: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The compiled pure pursuit of :meth:`~tnt_drake.planners.guidance.PathGuide.pure_pursuit`
    (``pts [M, 2]`` the resampled path, float64; ``ahead [B]`` look-aheads in points), or None
    where it does not apply (a model other than the two planar-step models, a non-CPU tensor).
    Returns ``controls[B, T, 2]`` and ``poses[B, T+1, 3]`` in ``x0``'s dtype; float64 inside."""
    if type(dynamics) not in (QuasiStatic6DoF, KinematicAckermann) or x0.device.type != "cpu":
        return None
    xs = x0.detach().reshape(-1).to(torch.float64).numpy()
    if not np.isfinite(xs).all():
        return None  # the reference raises or propagates as it does
    prm = dynamics.params
    p = np.zeros(_N_PARAMS)
    p[[_DT, _VMAX, _SMAX, _L]] = [dynamics.dt, prm.max_speed_mps, prm.max_steer_rad, prm.wheelbase_m]
    b = len(ahead)
    controls = np.empty((b, horizon, NU))
    poses = np.empty((b, horizon + 1, 3))
    _pure_pursuit_kernel(p, np.ascontiguousarray(pts, dtype=np.float64), np.asarray(ahead, dtype=np.int64),
                         int(window), float(ds), float(speed), float(slow_radius_m), float(xs[0]), float(xs[1]),
                         float(xs[5]), controls, poses)
    return torch.from_numpy(controls).to(x0.dtype), torch.from_numpy(poses).to(x0.dtype)


__all__ = ["FusedRollout", "NotFusable", "fuse", "pure_pursuit", "why_not_fused"]
