"""The JIT-compiled integration kernel of the `hydraulic` plant: floats and arrays in, array out.

Kept free of objects so numba compiles it in nopython mode; `hydraulic.py` packs the frozen
parameter dataclass into the flat SI vector `prm` (indices below) once per plant.

Scheme per substep h (see PLANTS.md, "Numerics"):
1. spool: trapezoidal rule of the linear second-order spool (exact damping to O((ω_v·h)²));
2. rod: velocity from the forces at the start of the substep (symplectic Euler), with the
   Karnopp band and zero-crossing stick logic (a velocity that would cross zero stops there
   unless the applied force exceeds break-away), then the position from the new velocity;
3. chambers: linearly-implicit Euler of dp/dt = β/V·(q − A·ẋ − q_leak) with the new velocity
   and V at the mid-point position. The orifice terms are taken implicitly (their Jacobian is
   always ≥ 0), so the stiff pressure/flow coupling near Δp → 0 cannot go unstable; with the
   valve closed the update is exactly the explicit one, which with step 2 is symplectic
   Euler on the oil springs: it conserves a modified energy and creates none.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numpy as np
import numpy.typing as npt

F64Array = npt.NDArray[np.float64]

# state vector layout
S_X_M = 0  # rod position, 0 = fully retracted
S_V_M_S = 1  # rod velocity, + = extending
S_PA_PA = 2  # cap-side chamber pressure, gauge Pa
S_PB_PA = 3  # rod-side chamber pressure, gauge Pa
S_SPOOL = 4  # spool position, normalised to ±1 = full travel
S_SPOOL_RATE = 5  # spool velocity, 1/s
N_STATE = 6

# parameter vector layout (all SI)
P_MASS = 0
P_AREA_A = 1
P_AREA_B = 2
P_STROKE = 3
P_V0_A = 4
P_V0_B = 5
P_BETA = 6
P_PS = 7
P_PT = 8
P_PFLOOR = 9
P_KV = 10  # full-opening flow coefficient, m³/s/√Pa
P_PTR2 = 11  # laminar transition pressure squared, Pa²
P_W_RATED = 12
P_SPOOL_W = 13
P_SPOOL_Z = 14
P_OVL_POS = 15
P_OVL_NEG = 16
P_LEAK = 17  # piston leakage conductance, m³/(s·Pa)
P_FS_POS = 18
P_FS_NEG = 19
P_FC_POS = 20
P_FC_NEG = 21
P_B_POS = 22
P_B_NEG = 23
P_V_STRIBECK = 24
P_STRIBECK_EXP = 25
P_END_RISE = 26
P_END_LEN = 27
P_STICK_BAND = 28
P_STOP_E = 29  # end-stop coefficient of restitution
P_FC_PRESS = 30  # pressure-loaded seals: friction per (p_A + p_B), N/Pa
N_PARAM = 31

_TINY = 1.0e-100  # far below any physical resolution, far above the subnormal range


def _advance_py(state: F64Array, w_volts: float, n_sub: int, h_s: float, prm: F64Array) -> F64Array:
    """Advance `state` by `n_sub` substeps of `h_s` with the valve voltage held at `w_volts`."""
    x = state[S_X_M]
    v = state[S_V_M_S]
    pa = state[S_PA_PA]
    pb = state[S_PB_PA]
    xs = state[S_SPOOL]
    vs = state[S_SPOOL_RATE]

    m = prm[P_MASS]
    area_a = prm[P_AREA_A]
    area_b = prm[P_AREA_B]
    stroke = prm[P_STROKE]
    v0a = prm[P_V0_A]
    v0b = prm[P_V0_B]
    beta = prm[P_BETA]
    ps = prm[P_PS]
    pt = prm[P_PT]
    pfloor = prm[P_PFLOOR]
    kv = prm[P_KV]
    ptr2 = prm[P_PTR2]
    wv = prm[P_SPOOL_W]
    zv = prm[P_SPOOL_Z]
    ovl_pos = prm[P_OVL_POS]
    ovl_neg = prm[P_OVL_NEG]
    leak = prm[P_LEAK]
    fs_pos0 = prm[P_FS_POS]
    fs_neg0 = prm[P_FS_NEG]
    fc_pos0 = prm[P_FC_POS]
    fc_neg0 = prm[P_FC_NEG]
    b_pos = prm[P_B_POS]
    b_neg = prm[P_B_NEG]
    v_st = prm[P_V_STRIBECK]
    st_exp = prm[P_STRIBECK_EXP]
    end_rise = prm[P_END_RISE]
    end_len = prm[P_END_LEN]
    band = prm[P_STICK_BAND]
    e_stop = prm[P_STOP_E]
    fc_press = prm[P_FC_PRESS]

    u = w_volts / prm[P_W_RATED]
    if u > 1.0:
        u = 1.0
    elif u < -1.0:
        u = -1.0
    wv2 = wv * wv
    two_zw = 2.0 * zv * wv
    # trapezoidal (Tustin) rule for the linear spool: keeps ζ and ω to O((ω·h)²), where
    # semi-implicit Euler would add ~ω·h/2 of damping. (I − hM/2)·z⁺ = (I + hM/2)·z + h·b·u
    hh = 0.5 * h_s
    d00 = 1.0
    d11 = 1.0 + hh * two_zw
    inv_det = 1.0 / (d00 * d11 + hh * hh * wv2)
    min_va = 0.1 * v0a
    min_vb = 0.1 * v0b

    for _ in range(n_sub):
        # 1. spool (mechanically limited to its full travel)
        rx = xs + hh * vs
        rv = vs + hh * (wv2 * (2.0 * u - xs) - two_zw * vs)
        xs = (d11 * rx + hh * rv) * inv_det
        vs = (d00 * rv - hh * wv2 * rx) * inv_det
        if xs > 1.0:
            xs = 1.0
            if vs > 0.0:
                vs = 0.0
        elif xs < -1.0:
            xs = -1.0
            if vs < 0.0:
                vs = 0.0

        # 2. rod: forces at the start of the substep
        force = pa * area_a - pb * area_b
        xc = min(max(x, 0.0), stroke)
        rise = 1.0 + end_rise * (math.exp(-xc / end_len) + math.exp(-(stroke - xc) / end_len))
        # pressure-loaded seals: F_c = F_c0 + f·(p_A + p_B) (gauge, >= 0), the same added to
        # the break-away force (0.0 when f = 0: the sums below are then exact no-ops)
        p_fric = 0.0
        if fc_press != 0.0 and pa + pb > 0.0:
            p_fric = fc_press * (pa + pb)
        fs_pos = fs_pos0 * rise + p_fric
        fs_neg = fs_neg0 * rise + p_fric
        fc_pos = fc_pos0 + p_fric
        fc_neg = fc_neg0 + p_fric
        if v == 0.0:
            # stuck: it breaks away only when the applied force exceeds static friction
            if force > fs_pos:
                vn = h_s * (force - fs_pos) / m
            elif force < -fs_neg:
                vn = h_s * (force + fs_neg) / m
            else:
                vn = 0.0
        else:
            if v > 0.0:
                f_fric = fc_pos + (fs_pos - fc_pos) * math.exp(-((v / v_st) ** st_exp)) + b_pos * v
            else:
                f_fric = (
                    -(fc_neg + (fs_neg - fc_neg) * math.exp(-((-v / v_st) ** st_exp))) + b_neg * v
                )
            acc = (force - f_fric) / m
            vn = v + h_s * acc
            if vn * v <= 0.0:
                # the rod passes v = 0 inside this substep, at t0 = −v/acc
                if -fs_neg <= force <= fs_pos:
                    vn = 0.0  # friction cannot reverse the motion: it sticks (no chatter)
                else:
                    # the applied force beats break-away: it reverses (or goes on) for the
                    # rest of the substep against static friction; with no friction this is
                    # exactly v + h·F/m, so the oil springs keep symplectic Euler's energy
                    t_rest = h_s + v / acc
                    if force > 0.0:
                        vn = t_rest * (force - fs_pos) / m
                    else:
                        vn = t_rest * (force + fs_neg) / m
            elif abs(vn) < band and -fs_neg <= force <= fs_pos:
                vn = 0.0  # Karnopp stick band
        xn = x + h_s * vn
        # rigid end stops: an impact reverses the velocity times the restitution e <= 1
        # (so it can only remove energy); if the applied force would cancel that rebound
        # within one substep the rod rests on the stop instead of micro-bouncing
        if xn < 0.0:
            vr = -e_stop * vn
            if vr * m <= h_s * max(-force, 0.0):
                xn = 0.0
                vn = 0.0
            else:
                xn = -e_stop * xn
                vn = vr
        elif xn > stroke:
            vr = -e_stop * vn
            if -vr * m <= h_s * max(force, 0.0):
                xn = stroke
                vn = 0.0
            else:
                xn = stroke + e_stop * (stroke - xn)
                vn = vr
        dx = xn - x
        xm = 0.5 * (x + xn)
        x = xn
        v = vn

        # 3. chambers
        va = v0a + area_a * xm
        if va < min_va:
            va = min_va
        vb = v0b + area_b * (stroke - xm)
        if vb < min_vb:
            vb = min_vb
        qa = 0.0
        qb = 0.0
        ja = leak
        jb = leak
        if xs > ovl_pos:
            kx = kv * (xs - ovl_pos) / (1.0 - ovl_pos)
            dp = ps - pa  # P -> A
            r = dp * dp + ptr2
            qa = kx * dp / r**0.25
            ja += kx * (0.5 * dp * dp + ptr2) / r**1.25
            dp = pb - pt  # B -> T
            r = dp * dp + ptr2
            qb = -kx * dp / r**0.25
            jb += kx * (0.5 * dp * dp + ptr2) / r**1.25
        elif xs < -ovl_neg:
            kx = kv * (-xs - ovl_neg) / (1.0 - ovl_neg)
            dp = pa - pt  # A -> T
            r = dp * dp + ptr2
            qa = -kx * dp / r**0.25
            ja += kx * (0.5 * dp * dp + ptr2) / r**1.25
            dp = ps - pb  # P -> B
            r = dp * dp + ptr2
            qb = kx * dp / r**0.25
            jb += kx * (0.5 * dp * dp + ptr2) / r**1.25
        q_leak = leak * (pa - pb)  # across the piston, A -> B
        ga = beta / va
        gb = beta / vb
        # displacement, not h·v: chamber volumes stay consistent with the position at impacts
        pa += ga * (h_s * (qa - q_leak) - area_a * dx) / (1.0 + h_s * ga * ja)
        pb += gb * (h_s * (qb + q_leak) + area_b * dx) / (1.0 + h_s * gb * jb)
        # the oil cavitates instead of going below the vapour floor
        if pa < pfloor:
            pa = pfloor
        if pb < pfloor:
            pb = pfloor
        # exponential decays (a chamber draining to tank, the settling spool) would run into
        # subnormal floats after a few seconds, which x86 handles ~100x slower: snap them
        if abs(pa - pt) < _TINY:
            pa = pt
        if abs(pb - pt) < _TINY:
            pb = pt
        if abs(vs) < _TINY:
            vs = 0.0

    out = np.empty(N_STATE)
    out[S_X_M] = x
    out[S_V_M_S] = v
    out[S_PA_PA] = pa
    out[S_PB_PA] = pb
    out[S_SPOOL] = xs
    out[S_SPOOL_RATE] = vs
    return out


_Kernel = Callable[[F64Array, float, int, float, F64Array], F64Array]


#: what an install without numba is told (numba is the `sim` extra, see pyproject.toml)
NUMBA_MISSING_HINT = (
    "numba is not installed: the hydraulic plant runs its kernel as plain Python, about 100x "
    "slower (7.4 ms instead of 0.07 ms per 0.1 s sample here: enough for a 10 Hz real-time "
    "board, not for fast lockstep runs or periods of a few ms); pip install 'hydrod[sim]'"
)


class _LazyKernel:
    """Compiles `_advance_py` with numba on first use, not at import: importing numba costs
    ~0.15 s, which every `hydrod` command paid through the plant registry, used or not.
    cache=True keeps the machine code in __pycache__ across processes.

    Without numba (a rig install leaves the `sim` extra out) the same function runs as plain
    Python, with one `numba_missing` warning per process: same numbers (a test compares the
    two), so the plant still works for a slow real-time board; the warning names the fix.
    """

    def __init__(self) -> None:
        self._fn: _Kernel | None = None

    def __call__(
        self, state: F64Array, w_volts: float, n: int, h_s: float, prm: F64Array
    ) -> F64Array:
        fn = self._fn
        if fn is None:
            fn = self._fn = _compile()
        return fn(state, w_volts, n, h_s, prm)


def _compile() -> _Kernel:
    try:
        import numba
    except ImportError:
        import structlog

        structlog.get_logger("sim_target").warning(
            "numba_missing", plant="hydraulic", detail=NUMBA_MISSING_HINT
        )
        return _advance_py
    return cast(_Kernel, numba.njit(cache=True, nogil=True)(_advance_py))


#: the compiled kernel (compiled on first call)
advance = _LazyKernel()
