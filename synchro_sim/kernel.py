"""Compiled inner loop: one RK4 substep of a sub-phase's CLF system.

The force laws of docs/model.md section 3 and the CLF solution of one
sub-phase (assembled by :class:`synchro_sim.dynamics.PhaseSystem`), compiled
with numba because the real-time node has about 150 us of CPU per 1 kHz tick
and the vibration study runs 200 simulations: interpreted, one right-hand
side took ~30 us; compiled it takes well under 1 us. The tests check every
law against its formula (tests/test_sim_physics.py). Results are identical
run to run (no fast-math, fixed operation order).

The functions of the substep loop are compiled with ``_nrt=False``: numba
then passes arrays between them without reference counting. With it, every
call increfs and decrefs each array argument and every slice (atomic
operations, about 30 per right-hand side), which cost more than the
arithmetic. They allocate nothing: the entry points allocate the scratch once
per call and pass it down, and the open-loop driver (drive_ticks), called a
few dozen times per run, takes its scratch from its caller and is itself
compiled so. A function that allocates (open_loop_force's np.interp) says
``_nrt=True`` so that it keeps the runtime when called from them.
benchmarks/bench_kernel.py shows where the loop's time goes.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# layout of the packed parameter vector (see pack_params)
(_GAP0, _HMIX, _FS, _FR, _VSC, _KVT, _KSQ, _MU, _CTQ, _CS, _CR, _CG, _W0, _AMP, _OM, _PH, _TPRE, _WPRE, _DF0, _DK,
 _LAY) = range(21)
N_PACKED = 21
#: Scratch of one RK4 substep: 10 states of 5, 4 power vectors of 9, aux, and 4 m for m <= 8 rows.
WORK_SIZE = 5 * 10 + 9 * 4 + 3 + 4 * 8


def pack_params(p, k_vt: float, k_sq: float, t_pre: float = 0.0, detent=(0.0, 0.0)) -> np.ndarray:
    """The scalars the kernel needs, in the order above.

    ``t_pre``: the presynchronizer's indexing torque in this sub-phase, N m (1a only).
    ``detent``: (F_0 N, K N/m) of the detent force F_0 + K u while it is overridden (1f, docs/model.md I-21).
    """
    return np.array([
        p.cone_clearance, p.mixed_clearance, p.sleeve_sliding_friction, p.ring_sliding_friction,
        p.sliding_velocity_scale, k_vt, k_sq, p.cone_mu, p.cone_torque_per_axial_force,
        p.sleeve_splash_loss, p.ring_drag_loss, p.gear_splash_loss,
        p.sleeve_speed, p.vibration_amplitude, 2.0 * math.pi * p.vibration_frequency, p.vibration_phase,
        t_pre, p.presync_speed_scale, detent[0], detent[1],
        1.0 if p.modified else 0.0,  # _LAY: the film and the cone act between ring and gear (Fig. 9)
    ])


@njit(cache=True, _nrt=False)
def _sleeve_motion(w0, amp, om, phase, cos_phase, t):
    """sleeve_motion() with ``cos_phase`` = cos(phase) given (a loop takes it once, not at every substep)."""
    if amp == 0.0:
        return w0 * t, w0, 0.0
    if om == 0.0:
        s = math.sin(phase)
        return (w0 + amp * s) * t, w0 + amp * s, 0.0
    ph = om * t + phase
    return w0 * t + amp / om * (cos_phase - math.cos(ph)), w0 + amp * math.sin(ph), amp * om * math.cos(ph)


@njit(cache=True, _nrt=False)
def sleeve_motion(w0, amp, om, phase, t):
    """Prescribed sleeve angle, speed, acceleration: omega_s = w0 + amp sin(om t + phase), theta_s(0) = 0."""
    return _sleeve_motion(w0, amp, om, phase, math.cos(phase), t)


@njit(cache=True, _nrt=False)
def _sleeve(pa, t):
    return _sleeve_motion(pa[_W0], pa[_AMP], pa[_OM], pa[_PH], math.cos(pa[_PH]), t)


@njit(cache=True, _nrt=False)
def _sleeve_c(pa, cos_phase, t):
    """_sleeve() with cos(pa[_PH]) given."""
    return _sleeve_motion(pa[_W0], pa[_AMP], pa[_OM], pa[_PH], cos_phase, t)


def _evaluate_ref(a_ref, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, powers, aux, full):
    """evaluate() with the sleeve's prescribed acceleration ``a_ref`` at that time given (the only use of t).

    ``full`` False: an RK4 stage, whose multipliers and ``aux`` nobody reads; only the multipliers the powers
    take (the drive's, row 0, and the friction rows fj) are computed, each by the same expression.
    """
    vs = v[0]
    ws = v[1]
    vr = v[2]
    wr = v[3]
    wg = v[4]
    modified = pa[_LAY] != 0.0
    if modified:  # the cone pair is ring and gear; the gear does not move axially
        gap = pa[_GAP0] - q[2]
        dw = wr - wg
        v_sq = vr
    else:
        gap = pa[_GAP0] - (q[0] - q[2])
        dw = ws - wr
        v_sq = vs - vr
    # tanh is not called at +-0 (tanh(+-0) is +-0): a body that does not slide axially (most stages of the
    # blocked and locked sub-phases) has exactly zero speed, and tanh is a good part of a right-hand side
    f_s = 0.0
    if pa[_FS] != 0.0:
        x = vs / pa[_VSC]
        f_s = pa[_FS] * (math.tanh(x) if x != 0.0 else x)
    f_r = 0.0
    if pa[_FR] != 0.0:
        x = vr / pa[_VSC]
        f_r = pa[_FR] * (math.tanh(x) if x != 0.0 else x)
    f_film = 0.0
    m_visc = 0.0
    t_mix = 0.0
    if flags[0]:
        h = gap if gap > pa[_HMIX] else pa[_HMIX]
        m_visc = pa[_KVT] / h * dw
        if flags[1]:
            f_film = pa[_KSQ] / (h * h * h) * v_sq
            if flags[2]:
                share = 1.0 - gap / pa[_HMIX] if gap > 0.0 else 1.0
                if share < 0.0:
                    share = 0.0
                load = f_film if f_film > 0.0 else 0.0
                if dw != 0.0:
                    t_mix = math.copysign(share * load * pa[_CTQ], dw)  # _CTQ = mu r_c / sin(alpha)
    # presynchronizer indexing torque (1a): cone friction under F_pre with a tanh-regularized sign; it is
    # part of the cone torque, booked with the viscous torque (both act before the sleeve's cone touches)
    pre_axial = 0.0
    if pa[_TPRE] != 0.0:
        m_visc += pa[_TPRE] * math.tanh(dw / pa[_WPRE])
        pre_axial = pa[_TPRE] / pa[_CTQ]  # F_pre = T_pre / (mu r_c / sin(alpha))
    # the detent being overridden (1f): the spring ring climbs its flank between the sleeve and its cone
    # carrier, and its axial force F_0 + K u is what presses the carrier on the ring's cone (I-21);
    # generic layout only (the modified layout's struts hold the sleeve until the detent gives)
    f_det = 0.0
    t_det = 0.0
    if pa[_DF0] != 0.0 or pa[_DK] != 0.0:
        f_det = pa[_DF0] + pa[_DK] * ((q[0] - q[2]) - pa[_GAP0])
        if dw != 0.0:
            t_det = math.copysign(f_det * pa[_CTQ], dw)
    if modified:
        q0_0 = force - f_s
        q0_1 = -pa[_CS] * ws
        q0_2 = -f_r - f_film
        q0_3 = -pa[_CR] * wr - m_visc - t_mix
        q0_4 = -pa[_CG] * wg + m_visc + t_mix
    else:
        q0_0 = force - f_s - f_film - f_det
        q0_1 = -pa[_CS] * ws - m_visc - t_mix - t_det
        q0_2 = -f_r + f_film + f_det
        q0_3 = -pa[_CR] * wr + m_visc + t_mix + t_det
        q0_4 = -pa[_CG] * wg
    for i in range(5):
        acc[i] = (P[i, 0] * q0_0 + P[i, 1] * q0_1 + P[i, 2] * q0_2 + P[i, 3] * q0_3 + P[i, 4] * q0_4
                  + pg[i] * a_ref)
    if full:
        for i in range(lg.shape[0]):
            lam[i] = (L[i, 0] * q0_0 + L[i, 1] * q0_1 + L[i, 2] * q0_2 + L[i, 3] * q0_3 + L[i, 4] * q0_4
                      + lg[i] * a_ref)
    else:
        lam[0] = (L[0, 0] * q0_0 + L[0, 1] * q0_1 + L[0, 2] * q0_2 + L[0, 3] * q0_3 + L[0, 4] * q0_4
                  + lg[0] * a_ref)
        for n in range(fj.shape[0]):
            i = fj[n]
            lam[i] = (L[i, 0] * q0_0 + L[i, 1] * q0_1 + L[i, 2] * q0_2 + L[i, 3] * q0_3 + L[i, 4] * q0_4
                      + lg[i] * a_ref)
    cone_loss = 0.0
    chamfer_loss = 0.0
    for n in range(fj.shape[0]):
        j = fj[n]
        pw = -lam[j] * (fw[n, 0] * vs + fw[n, 1] * ws + fw[n, 2] * vr + fw[n, 3] * wr + fw[n, 4] * wg)
        if fkind[n] == 0:
            cone_loss += pw
        else:
            chamfer_loss += pw
    powers[0] = force * vs
    powers[1] = -lam[0] * ws
    powers[2] = pa[_CS] * ws * ws + pa[_CR] * wr * wr + pa[_CG] * wg * wg
    powers[3] = f_s * vs + f_r * vr
    powers[4] = f_film * v_sq
    powers[5] = m_visc * dw
    powers[6] = t_mix * dw
    powers[7] = cone_loss + t_det * dw
    powers[8] = chamfer_loss
    if full:
        aux[0] = f_film + pre_axial + f_det
        aux[1] = m_visc + t_det
        aux[2] = t_mix


_evaluate_ref_inline = njit(_nrt=False, inline="always")(_evaluate_ref)  # evaluate's and rk4's call sites


@njit(cache=True, _nrt=False)
def evaluate(t, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, powers, aux):
    """Fill ``acc`` (5), ``lam`` (m), ``powers`` (9) and ``aux`` (3) at one state.

    ``aux`` = (squeeze-film force, viscous torque, mixed-friction torque).
    """
    _evaluate_ref_inline(_sleeve(pa, t)[2], q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, powers,
                         aux, True)


@njit(cache=True, _nrt=False)
def rk4(t, q, v, e, h, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, qn, vn, en,
        acc_end, lam_end, pw_end, aux_end, work):
    """One projected RK4 substep from (q, v, e) at t to qn, vn, en at t + h.

    ``acc_end``, ``lam_end``, ``pw_end``, ``aux_end`` receive the evaluation
    at the new state (events and outputs need it; it costs one more
    right-hand side and saves a second call from Python). ``work`` is scratch
    of WORK_SIZE (no allocation per substep).
    """
    _rk4(t, q, v, e, h, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, qn, vn, en,
         acc_end, lam_end, pw_end, aux_end, _rk4_views(work, lg.shape[0]), False, math.cos(pa[_PH]))


def _rk4_views_py(work, m):
    """The views of rk4's scratch ``work`` (WORK_SIZE) for ``m`` multipliers, as one tuple.

    (a1 .. a4, q2, v2, q3, v3, q4, v4, p1 .. p4, aux, lam, imp, rqv): the stages' accelerations, states
    and powers, and the projection's scratch. A caller that takes many substeps makes them once (a slice
    costs a few instructions, and a substep took 18 of them).
    """
    return (work[0:5], work[5:10], work[10:15], work[15:20], work[20:25], work[25:30], work[30:35], work[35:40],
            work[40:45], work[45:50], work[50:59], work[59:68], work[68:77], work[77:86], work[86:89],
            work[89:89 + m], work[89 + m:89 + 2 * m], work[89 + 2 * m:89 + 4 * m])


_rk4_views = njit(_nrt=False, inline="always")(_rk4_views_py)


def _rk4_py(t, q, v, e, h, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, qn, vn, en,
         acc_end, lam_end, pw_end, aux_end, wv, have1, cos_phase):
    """rk4() on the views ``wv`` of its scratch (_rk4_views); ``have1``: wv's a1 and p1 (work[0:5] and
    work[50:59]) already hold the first stage's acc and powers (the evaluation at (t, q, v)), which is
    then not repeated. ``cos_phase``: cos(pa[_PH]), for the sleeve's angle (_sleeve_c).

    The five right-hand sides (four stages and the new state) come from one
    call site in a loop, so that evaluate is inlined once (and this into
    advance's one call site: the call with its ~30 arrays costs about as much
    as a right-hand side). The sleeve's prescribed motion is taken once per
    time the substep visits (t + h/2 for stages 2 and 3; t + h for stage 4,
    the projection and the new state): the same function of the same time,
    so the same numbers, and with a vibrating driveline its sines are a good
    part of a right-hand side.
    """
    a1, a2, a3, a4, q2, v2, q3, v3, q4, v4, p1, p2, p3, p4, aux, lam, imp, rqv = wv
    hh = 0.5 * h
    a_mid = th_end = w_end = a_end = 0.0
    for stage in range(1 if have1 else 0, 5):
        if stage == 0:
            a_ref = _sleeve(pa, t)[2]
            qs, vs, a_out, lam_out, p_out, aux_out = q, v, a1, lam, p1, aux
        elif stage == 1:
            for i in range(5):
                q2[i] = q[i] + hh * v[i]
                v2[i] = v[i] + hh * a1[i]
            a_mid = _sleeve(pa, t + hh)[2]
            a_ref = a_mid
            qs, vs, a_out, lam_out, p_out, aux_out = q2, v2, a2, lam, p2, aux
        elif stage == 2:
            for i in range(5):
                q3[i] = q[i] + hh * v2[i]
                v3[i] = v[i] + hh * a2[i]
            a_ref = a_mid
            qs, vs, a_out, lam_out, p_out, aux_out = q3, v3, a3, lam, p3, aux
        elif stage == 3:
            for i in range(5):
                q4[i] = q[i] + h * v3[i]
                v4[i] = v[i] + h * a3[i]
            th_end, w_end, a_end = _sleeve_c(pa, cos_phase, t + h)
            a_ref = a_end
            qs, vs, a_out, lam_out, p_out, aux_out = q4, v4, a4, lam, p4, aux
        else:
            h6 = h / 6.0
            for i in range(5):
                qn[i] = q[i] + h6 * (v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i])
                vn[i] = v[i] + h6 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i])
            for i in range(9):
                en[i] = e[i] + h6 * (p1[i] + 2.0 * p2[i] + 2.0 * p3[i] + p4[i])
            _project_ref_inline(th_end, w_end, qn, vn, G, phi, c, S, imp, rqv, False)  # at t + h; no impulses
            a_ref = a_end
            qs, vs, a_out, lam_out, p_out, aux_out = qn, vn, acc_end, lam_end, pw_end, aux_end
        _evaluate_ref_inline(a_ref, qs, vs, force, pa, flags, P, pg, L, lg, fj, fkind, fw, a_out, lam_out, p_out,
                             aux_out, stage == 4)  # the stages' multipliers and aux are not read


_rk4 = njit(cache=True, _nrt=False)(_rk4_py)
_rk4_inline = njit(_nrt=False, inline="always")(_rk4_py)


def _project_ref(th_ref, w_ref, q, v, G, phi, c, S, imp, rqv, impulses):
    """project() with the sleeve's prescribed angle and speed at that time given (the only use of t);
    ``impulses`` False: ``imp`` is left alone (an RK4 substep's projection does not read it)."""
    m = c.shape[0]
    rq = rqv[0:m]
    rv = rqv[m:2 * m]
    for j in range(m):
        sq = -c[j]
        sv = 0.0
        for i in range(5):
            sq += phi[j, i] * q[i]
            sv += phi[j, i] * v[i]
        if j == 0:
            sq -= th_ref
            sv -= w_ref
        rq[j] = sq
        rv[j] = sv
    for i in range(5):
        dq = 0.0
        dv = 0.0
        for j in range(m):
            dq += G[i, j] * rq[j]
            dv += G[i, j] * rv[j]
        q[i] -= dq
        v[i] -= dv
    if not impulses:
        return
    for i in range(m):
        s = 0.0
        for j in range(m):
            s += S[i, j] * rv[j]
        imp[i] = s


_project_ref_inline = njit(_nrt=False, inline="always")(_project_ref)


@njit(cache=True, _nrt=False)
def project(t, q, v, pa, G, phi, c, S, imp, rqv):
    """In place: M-orthogonal projection of (q, v) onto Phi = 0, dPhi/dt = 0.

    Exact in one step because the rows are linear; on entry into a sub-phase
    it is the plastic impact law of the new contacts. ``imp`` receives the
    constraint impulses S (Phi_q v - r'(t)) of the velocity correction;
    ``rqv`` is scratch of 2 m.
    """
    th_ref, w_ref, _ = _sleeve(pa, t)
    _project_ref_inline(th_ref, w_ref, q, v, G, phi, c, S, imp, rqv, True)


@njit(cache=True, _nrt=False, inline="always")  # small, and called at every substep
def event_values(rows, rows2, use_min, q, v, lam, force, g):
    """Event functions (linear rows, see synchro_sim.events) into ``g``."""
    m = lam.shape[0]
    for r in range(rows.shape[0]):
        s = rows[r, 16] + rows[r, 17] * force
        for i in range(5):
            s += rows[r, i] * q[i] + rows[r, 5 + i] * v[i]
        for j in range(m):
            s += rows[r, 10 + j] * lam[j]
        if use_min[r]:
            s2 = rows2[r, 16] + rows2[r, 17] * force
            for i in range(5):
                s2 += rows2[r, i] * q[i] + rows2[r, 5 + i] * v[i]
            for j in range(m):
                s2 += rows2[r, 10 + j] * lam[j]
            if s2 < s:
                s = s2
        g[r] = s


#: Scratch of advance() besides its substep's WORK_SIZE: the new and the trial state (q, v, e: 19 each) and
#: the trial evaluation (acc 5, powers 9, aux 3), plus 2 ne event values and m multipliers.
ADVANCE_FIXED = 2 * 19 + 5 + 9 + 3 + WORK_SIZE


@njit(cache=True)
def advance_scratch(ne, m):
    """Scratch for advance() with ``ne`` event functions and ``m`` multipliers (allocate once, reuse)."""
    return np.empty(ADVANCE_FIXED + 2 * ne + m)


@njit(cache=True, _nrt=False)
def _copy(dst, src):
    for i in range(dst.shape[0]):
        dst[i] = src[i]


#: How far the evaluation in advance()'s ``acc``/``pw`` on entry can stand for its first substep's first
#: stage, the right-hand side at (t0, q, v, force): not at all, at (q, v, force) but perhaps another time
#: (enough when the sleeve's acceleration, the only use of t, is 0 for all t), or at exactly t0.
EVAL_NONE, EVAL_STATE, EVAL_EXACT = range(3)
_STEP, _TRY, _LAND = range(3)


def _advance_views_py(scratch, out, ne, m, pa):
    """What advance() takes per call, made once: the views of its ``scratch`` (advance_scratch(ne, m)): (qn,
    vn, en, qt, vt, et, acc_t, pw_t, aux_t, gn, gt, lam_t), its substep's (_rk4_views), those of ``out``
    (acc, lam, powers, aux) and cos(pa[_PH]) (_sleeve_c). The open-loop driver makes them once per call
    instead of once per substep."""
    work = scratch[55:55 + WORK_SIZE]
    o = ADVANCE_FIXED
    return ((scratch[0:5], scratch[5:10], scratch[10:19], scratch[19:24], scratch[24:29], scratch[29:38],
             scratch[38:43], scratch[43:52], scratch[52:55], scratch[o:o + ne], scratch[o + ne:o + 2 * ne],
             scratch[o + 2 * ne:o + 2 * ne + m]), _rk4_views(work, m),
            (out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m]), math.cos(pa[_PH]))


_advance_views = njit(_nrt=False, inline="always")(_advance_views_py)


def _advance_scratch(t0, t_target, n, q, v, e, g, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S,
                     rows, rows2, use_min, tol, out, scratch, fresh):
    """advance() on its scratch (see _advance)."""
    return _advance_inline(t0, t_target, n, q, v, e, g, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c,
                           S, rows, rows2, use_min, tol, out,
                           _advance_views(scratch, out, g.shape[0], lg.shape[0], pa), fresh)


def _advance(t0, t_target, n, q, v, e, g, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S,
             rows, rows2, use_min, tol, out, views, fresh):
    """Advance (q, v, e, g) in place by ``n`` equal substeps to ``t_target``.

    Stops at the first event (a function of ``g`` turning >= 0), located by
    re-integrating the substep with an Illinois search on its length until the
    bracket is below ``tol``; the state is that of the upper bracket end.
    ``out`` = acc(5) | lam(m) | powers(9) | aux(3) receives the evaluation at
    the returned state. ``views``: _advance_views of a scratch from advance_scratch and ``out``. ``fresh``
    (EVAL_*): what the acc and powers in ``out`` are on entry.

    A substep's first stage is the right-hand side at its start, which the
    previous substep has evaluated at its end (same state, same force, and
    the same time: both are t + h); the search's re-integrations start from
    the same state. That evaluation is taken over instead of repeated, which
    gives the same numbers.

    Returns (time reached, index of the event fired or -1, EVAL_EXACT if the
    evaluation left in ``out`` was made at exactly the time reached, else EVAL_STATE).
    """
    h = (t_target - t0) / n
    ne = g.shape[0]
    sv, wv, ov, cos_phase = views
    acc, lam, pw, aux = ov
    qn, vn, en, qt, vt, et, acc_t, pw_t, aux_t, gn, gt, lam_t = sv
    a1 = wv[0]  # the first stage's acc and powers (_rk4_views)
    p1 = wv[10]
    have1 = fresh == EVAL_EXACT or (fresh == EVAL_STATE and pa[_AMP] == 0.0)  # sleeve_motion: 0 if amp == 0
    exact = False
    t = t0
    k = 0
    # One _rk4 call site (inlined once): each pass integrates from (t, q, v, e) either the substep (_STEP),
    # a trial of the event search on its length (_TRY) or the substep up to the event found (_LAND).
    mode = _STEP
    fired = -1
    best = h
    r = 0
    searching = False
    lo = hi = glo = ghi = tau = 0.0
    side = 0
    while True:
        if mode == _STEP:
            if have1:
                _copy(a1, acc)
                _copy(p1, pw)
            hc, oq, ov, oe, oacc, olam, opw, oaux, og, have = h, qn, vn, en, acc, lam, pw, aux, gn, have1
        elif mode == _TRY:
            hc, oq, ov, oe, oacc, olam, opw, oaux, og, have = tau, qt, vt, et, acc_t, lam_t, pw_t, aux_t, gt, True
        else:
            hc, oq, ov, oe, oacc, olam, opw, oaux, og, have = best, qn, vn, en, acc, lam, pw, aux, gn, True
        _rk4_inline(t, q, v, e, hc, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, oq, ov, oe,
                    oacc, olam, opw, oaux, wv, have, cos_phase)
        event_values(rows, rows2, use_min, oq, ov, olam, force, og)
        if mode == _LAND:
            _copy(q, qn)
            _copy(v, vn)
            _copy(e, en)
            _copy(g, gn)
            return t + best, fired, EVAL_EXACT  # _rk4 evaluated at t + best
        if mode == _STEP:  # the rows that cross zero in this substep are searched in turn
            fired = -1
            best = h
            r = -1
            searching = False
        elif gt[r] >= 0.0:  # the Illinois step of row r's search
            hi = tau
            ghi = gt[r]
            if side == 1:
                glo *= 0.5
            side = 1
        else:
            lo = tau
            glo = gt[r]
            if side == -1:
                ghi *= 0.5
            side = -1
        mode = _STEP
        while True:  # the next trial of row r, or the next row that crosses, or the end of the substep
            if searching:
                if hi - lo > tol:
                    tau = hi - ghi * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
                    span = hi - lo
                    if tau < lo + 0.01 * span:
                        tau = lo + 0.01 * span
                    if tau > hi - 0.01 * span:
                        tau = hi - 0.01 * span
                    mode = _TRY
                    break
                if fired < 0 or hi < best:
                    fired = r
                    best = hi
                searching = False
            r += 1
            if r >= ne:
                mode = _LAND if fired >= 0 else _STEP
                break
            if g[r] < 0.0 <= gn[r]:
                lo = 0.0
                hi = h
                glo = g[r]
                ghi = gn[r]
                side = 0
                searching = True
        if mode == _STEP:  # no event: the substep is taken
            _copy(q, qn)
            _copy(v, vn)
            _copy(e, en)
            _copy(g, gn)
            have1 = True
            if k == n - 1:
                exact = t + h == t_target  # _rk4 evaluated the new state at t + h
                t = t_target
                break
            t = t + h
            k += 1
    fresh_out = EVAL_EXACT if exact else EVAL_STATE
    return t, -1, fresh_out


_advance_inline = njit(_nrt=False, inline="always")(_advance)  # the open-loop driver's one call site
advance = njit(cache=True, _nrt=False)(_advance_scratch)
# (at most 30 arguments: a call with more is compiled as f(*args), which numba cannot inline)


# --------------------------------------------------------------------------------------------
# Packed entry points. A call from Python costs about 0.1 us per argument to type-check, which
# at ~30 arguments was more than the substep itself; the per-phase arrays therefore travel in
# one float buffer and one int buffer (layout: pack_phase) and the event rows in a third.

def pack_phase(pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S):
    """The per-phase arrays as (fbuf, ibuf) for the packed entry points."""
    m = lg.shape[0]
    nf = fj.shape[0]
    fbuf = np.concatenate([pa, P.ravel(), pg, L.ravel(), lg, fw.ravel(), G.ravel(), phi.ravel(), c,
                           S.ravel()]).astype(np.float64)
    ibuf = np.concatenate([np.array([m, nf], dtype=np.int64), flags.astype(np.int64), fj.astype(np.int64),
                           fkind.astype(np.int64)])
    return fbuf, ibuf


def pack_events(rows, rows2):
    """Event rows as one buffer: the plain rows, then the rows combined by minimum (zeros: unused)."""
    return np.ascontiguousarray(np.vstack([rows, rows2]), dtype=np.float64)


def _unpack_py(fbuf, ibuf):
    m = ibuf[0]
    nf = ibuf[1]
    o = N_PACKED
    pa = fbuf[0:o]
    P = fbuf[o:o + 25].reshape((5, 5))
    o += 25
    pg = fbuf[o:o + 5]
    o += 5
    L = fbuf[o:o + 5 * m].reshape((m, 5))
    o += 5 * m
    lg = fbuf[o:o + m]
    o += m
    fw = fbuf[o:o + 5 * nf].reshape((nf, 5))
    o += 5 * nf
    G = fbuf[o:o + 5 * m].reshape((5, m))
    o += 5 * m
    phi = fbuf[o:o + 5 * m].reshape((m, 5))
    o += 5 * m
    c = fbuf[o:o + m]
    o += m
    S = fbuf[o:o + m * m].reshape((m, m))
    flags = ibuf[2:5]
    fj = ibuf[5:5 + nf]
    fkind = ibuf[5 + nf:5 + 2 * nf]
    return pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S


_unpack = njit(cache=True)(_unpack_py)
# the views without reference counts, for the _nrt=False driver (they live no longer than its call)
_unpack_borrowed = njit(cache=True, _nrt=False)(_unpack_py)


@njit(cache=True, _nrt=False)
def _mark_min_rows(rows2, use_min):
    """use_min[r] = 1 where event row r is combined by minimum with its second row (nonzero), else 0."""
    for r in range(rows2.shape[0]):
        use_min[r] = 0
        for i in range(rows2.shape[1]):
            if rows2[r, i] != 0.0:
                use_min[r] = 1
                break


@njit(cache=True)
def _split_events(ebuf):
    ne = ebuf.shape[0] // 2
    rows = ebuf[:ne]
    rows2 = ebuf[ne:]
    use_min = np.zeros(ne, dtype=np.int64)
    _mark_min_rows(rows2, use_min)
    return rows, rows2, use_min


@njit(cache=True)
def evaluate_packed(t, q, v, force, fbuf, ibuf, out):
    """evaluate() into ``out`` = acc(5) | lam(m) | powers(9) | aux(3)."""
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    m = lg.shape[0]
    evaluate(t, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, out[0:5], out[5:5 + m],
             out[5 + m:14 + m], out[14 + m:17 + m])


@njit(cache=True)
def events_packed(t, q, v, force, fbuf, ibuf, ebuf, out, g):
    """evaluate() into ``out`` and the event functions at the same state into ``g``."""
    evaluate_packed(t, q, v, force, fbuf, ibuf, out)
    rows, rows2, use_min = _split_events(ebuf)
    m = ibuf[0]
    event_values(rows, rows2, use_min, q, v, out[5:5 + m], force, g)


@njit(cache=True)
def project_packed(t, q, v, fbuf, ibuf, imp):
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    project(t, q, v, pa, G, phi, c, S, imp, np.empty(2 * c.shape[0]))


@njit(cache=True)
def rk4_packed(t, q, v, e, h, force, fbuf, ibuf, qn, vn, en, out):
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    m = lg.shape[0]
    rk4(t, q, v, e, h, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, qn, vn, en,
        out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m], np.empty(WORK_SIZE))


@njit(cache=True)
def advance_packed(t0, t_target, n, q, v, e, g, force, tol, fbuf, ibuf, ebuf, out, recheck):
    """advance() with packed arrays; ``out`` receives the evaluation at the returned state.

    ``recheck``: the force has just changed in a sub-phase whose events depend on
    it; the event functions are first re-evaluated at the start state, and if
    one already holds the call returns (t0, -2) without stepping (``g`` and
    ``out`` then hold the start state's values).
    """
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    rows, rows2, use_min = _split_events(ebuf)
    m = lg.shape[0]
    if recheck:
        evaluate(t0, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, out[0:5], out[5:5 + m],
                 out[5 + m:14 + m], out[14 + m:17 + m])
        event_values(rows, rows2, use_min, q, v, out[5:5 + m], force, g)
        for r in range(g.shape[0]):
            if g[r] >= 0.0:
                return t0, -2
    fresh = EVAL_EXACT if recheck else EVAL_NONE  # the evaluation just made, or whatever ``out`` holds
    t, fired, _ = advance(t0, t_target, n, q, v, e, g, force, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c,
                          S, rows, rows2, use_min, tol, out, advance_scratch(g.shape[0], m), fresh)
    return t, fired


# --------------------------------------------------------------------------------------------
# Compiled driver loop for open-loop profiles (synchro_sim.openloop). It runs the ticks of
# synchro_sim.simulate.simulate -- profile, sample, step_to's substep loop with its substep rule
# (dt_max, or film_step's in the film phases) -- without returning to Python until an event fires,
# and calls the same film_step/evaluate/advance as the per-tick path, so both give the same bits.
# The event, and the rest of its tick, are the stepper's (Stepper._transition, Stepper.step_to).

#: Columns of one recorded sample: t, q (5), qd (5), then the multiplier slots, then REC_TAIL.
REC_HEAD = 11
#: After the slots: shift force, cone torque, cone normal force, chamfer force, spline torque,
#: drive torque, slip, friction power.
REC_TAIL = 8
#: Layout of the driver's float state ``fs`` (then the profile's settings from FS_FPAR on) and int state
#: ``ist`` (then room for the sub-phase's use_min flags, see drive_scratch).
FS_T, FS_FORCE, FS_PHASE_START, FS_T_TARGET, FS_H_MAX, FS_TOL, FS_PSTATE, FS_FPAR = range(8)
IS_K, IS_N_MAX, IS_PERIOD_NS, IS_NREC, IS_VALID, IS_FORCE_DEP, IS_PHASE_CLASS, IS_FIRED, IS_OKIND = range(9)
N_IS = 9
#: Return codes of drive_ticks.
DRIVE_TICKS_DONE, DRIVE_EVENT, DRIVE_FULL = range(3)
#: Layout of the output recipe ``orec`` (see pack_output_recipe).
_OR_KIND, _OR_C1, _OR_C2, _OR_CCOEF, _OR_CH, _OR_CHCOEF, _OR_SPL, _OR_SIN, _OR_SLOTS = range(9)


def pack_output_recipe(system, sin_alpha: float) -> np.ndarray:
    """A phase system's recipe of derived outputs (PhaseSystem.derived) as numbers for drive_ticks."""
    r = system.cone_recipe
    if r[0] == "dry":
        cone = (0.0, r[1], -1.0, r[2])
    elif r[0] == "stick":
        cone = (1.0, r[1], r[2], 0.0)
    else:
        cone = (2.0, -1.0, -1.0, 0.0)
    c = system.chamfer_recipe
    chamfer = (c[0], c[1]) if c is not None else (-1.0, 0.0)
    spline = system.spline_row if system.spline_row is not None else -1.0
    return np.array([*cone, *chamfer, spline, sin_alpha, *system.slot_index], dtype=np.float64)


@njit(cache=True, _nrt=False)
def _py_min(a, b):
    """Python's min(a, b): ``a`` unless ``b`` is smaller (keeps the sign of a zero as Python does)."""
    return b if b < a else a


@njit(cache=True, _nrt=False)
def _py_max(a, b):
    return b if b > a else a


#: Layout of a sub-phase's state-dependent substep rule ``rule`` (see Stepper._film_rule and film_step).
(FR_PRESYNC, FR_PRESYNC_RATE, FR_PRESYNC_SPEED, FR_FILM, FR_GAP0, FR_HMIX, FR_FILM_NUM, FR_SIN, FR_MASS,
 FR_GAP_STEP, FR_TAU_STEP, FR_CHUNK, FR_DW_A, FR_DW_B, FR_GAP_I, FR_GAP_J) = range(16)
N_FR = 16


@njit(cache=True, _nrt=False)
def film_step(rule, q, v):
    """Largest substep that resolves the squeeze film and the presynchronizer's friction sign, s (inf: none).

    The rule of Stepper._film_step, evaluated from the numbers of ``rule``
    (FR_*): in 1a with a presynchronizer the cone pair's relative speed
    v[FR_DW_A] - v[FR_DW_B] may turn by at most
    FR_GAP_STEP of itself (or of its regularization scale) per substep; in the
    film phases the gap may close by at most FR_GAP_STEP of itself, and the
    substep is at most FR_TAU_STEP of the film's damping time constant
    m / c(h), with c(h) = FR_FILM_NUM / (h^3 sin(alpha)) (forces.squeeze_film_coefficient).
    Python's min/max semantics and operation order, so both paths take the same substeps.
    """
    h = math.inf
    if rule[FR_PRESYNC] != 0.0:
        dw = abs(v[int(rule[FR_DW_A])] - v[int(rule[FR_DW_B])])
        h = rule[FR_GAP_STEP] * _py_max(dw, rule[FR_PRESYNC_SPEED]) / rule[FR_PRESYNC_RATE]
    if rule[FR_FILM] != 0.0:
        # the gap is FR_GAP0 - (q[i] - q[j]), or FR_GAP0 - q[i] for j < 0
        i = int(rule[FR_GAP_I])
        j = int(rule[FR_GAP_J])
        gap = _py_max(rule[FR_GAP0] - (q[i] - q[j] if j >= 0 else q[i]), rule[FR_HMIX])
        closing = abs(v[i] - v[j]) if j >= 0 else abs(v[i])
        if closing > 0.0:
            h = _py_min(h, rule[FR_GAP_STEP] * gap / closing)
        c = rule[FR_FILM_NUM] / (math.pow(gap, 3.0) * rule[FR_SIN])
        h = _py_min(h, rule[FR_TAU_STEP] * rule[FR_MASS] / c)
    return _py_max(h, 1e-7)


@njit(cache=True, _nrt=True)  # np.interp allocates; callable from the _nrt=False loop
def _table_force(tab, t):
    return np.interp(t, tab[0], tab[1])


@njit(cache=True, _nrt=False)
def open_loop_force(kind, fpar, tab, k, t, phase_class, phase_start, state):
    """Force of an encoded open-loop profile (synchro_sim.profiles.encode_open_loop) at tick ``k``.

    The same operations as the profile classes' __call__. ``state[0]`` is the
    paper schedule's remembered bump start (NaN: none), updated in place.
    """
    if kind == 0:  # paper
        if phase_class == 1:
            f = fpar[2] + fpar[3] * (t - phase_start)
        elif phase_class == 2:
            if math.isnan(state[0]):
                state[0] = phase_start
            f = fpar[4] + fpar[3] * (t - state[0])
        else:
            state[0] = math.nan
            return _py_min(fpar[0] * t, fpar[1])
        return _py_min(_py_max(f, fpar[5]), fpar[1])
    if kind == 1:  # ramp
        return _py_min(fpar[0] * t, fpar[1])
    if kind == 2:  # step
        return fpar[0]
    if kind == 3:  # table
        return _table_force(tab, t)
    n = tab.shape[1]  # sequence: the last force holds
    return tab[0, k if k < n else n - 1]


@njit(cache=True, _nrt=False)
def _record(row, t, q, v, out, m, orec, command):
    """One sample as Stepper.sample_row builds it, into ``row``."""
    nslot = row.shape[0] - REC_HEAD - REC_TAIL
    lam = out[5:5 + m]
    powers = out[5 + m:14 + m]
    aux = out[14 + m:17 + m]
    row[0] = t
    for i in range(5):
        row[1 + i] = q[i]
        row[6 + i] = v[i]
    for j in range(nslot):
        row[REC_HEAD + j] = 0.0
    for j in range(m):
        row[REC_HEAD + int(orec[_OR_SLOTS + j])] = lam[j]
    kind = orec[_OR_KIND]
    if kind == 0.0:
        cone_axial = lam[int(orec[_OR_C1])]
        cone_torque = orec[_OR_CCOEF] * cone_axial
    elif kind == 1.0:
        cone_axial = lam[int(orec[_OR_C1])]
        cone_torque = -lam[int(orec[_OR_C2])]
    else:
        cone_axial = aux[0]
        cone_torque = aux[1] + aux[2]
    chamfer = orec[_OR_CHCOEF] * lam[int(orec[_OR_CH])] if orec[_OR_CH] >= 0.0 else 0.0
    spline = lam[int(orec[_OR_SPL])] if orec[_OR_SPL] >= 0.0 else 0.0
    o = REC_HEAD + nslot
    row[o] = command
    row[o + 1] = cone_torque
    row[o + 2] = cone_axial / orec[_OR_SIN]
    row[o + 3] = chamfer
    row[o + 4] = spline
    row[o + 5] = -lam[0]
    row[o + 6] = v[1] - v[4]
    row[o + 7] = powers[5] + powers[6] + powers[7]


def drive_scratch(ne: int, m: int) -> int:
    """Length of drive_ticks' ``work`` for ``ne`` event rows and ``m`` multipliers (ist needs N_IS + ne)."""
    return ADVANCE_FIXED + 2 * ne + m


@njit(cache=True, _nrt=False)
def drive_ticks(fs, ist, q, v, e, g, out, fbuf, ibuf, ebuf, orec, rule, tab, rec, work, phase_start, n_max,
                force_dep, phase_class, valid):
    """Run control ticks of one sub-phase under an encoded open-loop profile.

    State in and out: ``fs`` (floats, FS_*; the profile's settings from
    FS_FPAR on, its remembered state at FS_PSTATE), ``ist`` (ints, IS_*; the
    profile's kind at IS_OKIND), q, v, e, g and ``out`` (the evaluation at the
    current state, valid if ist[IS_VALID]). Each tick: the profile's command,
    the sample into column ``rec[:, ist[IS_NREC]]`` (one row per recorded quantity, so that each
    series is one contiguous copy) and step_to's substep loop: equal
    substeps of at most fs[FS_H_MAX] or, where the sub-phase's ``rule``
    (film_step) asks for shorter ones, FR_CHUNK substeps of its length before
    it is chosen again.

    A call that starts inside a tick (fs[FS_T] < fs[FS_T_TARGET]: the event that
    ended the previous call has been handled) first finishes that tick as
    ``Stepper.step_to(fs[FS_T_TARGET], force)`` does after an event: the same
    substep loop under the held force, without the re-check of a new force.

    ``work`` is scratch of at least drive_scratch(ne, m) and ``ist`` has N_IS
    + ne entries: the call allocates nothing and counts no references (a
    call from Python costs about a microsecond more with them).

    The stretch's sub-phase settings come as arguments (the caller knows them
    as Python numbers; writing them into ``fs`` and ``ist`` from Python cost
    more than the call): the sub-phase's start time, the tick count to stop at,
    whether its events depend on the force, its class for the profile
    (profiles.phase_class) and whether ``out`` holds the evaluation at the
    current state. They are stored at FS_PHASE_START, IS_N_MAX, IS_FORCE_DEP,
    IS_PHASE_CLASS and IS_VALID as before.

    Returns (status, t, force, t_target, k, nrec, fired, valid): what the call
    leaves at FS_T, FS_FORCE, FS_T_TARGET, IS_K, IS_NREC, IS_FIRED and
    IS_VALID, as numbers (reading them back from the arrays costs Python more
    than the tuple). The status is DRIVE_TICKS_DONE (n_max ticks), DRIVE_EVENT
    (``fired``: the event row, or -2 when an event holds at once under a new
    force; the tick, which ends at ``t_target``, is then unfinished) or
    DRIVE_FULL (no room in ``rec``).
    """
    fs[FS_PHASE_START] = phase_start
    ist[IS_N_MAX] = n_max
    ist[IS_FORCE_DEP] = force_dep
    ist[IS_PHASE_CLASS] = phase_class
    ist[IS_VALID] = valid
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack_borrowed(fbuf, ibuf)
    ne = ebuf.shape[0] // 2
    rows = ebuf[:ne]
    rows2 = ebuf[ne:]
    use_min = ist[N_IS:N_IS + ne]
    _mark_min_rows(rows2, use_min)
    m = lg.shape[0]
    status = _drive(fs, ist, q, v, e, g, out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m], out,
                    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, rows, rows2, use_min, orec, rule,
                    ist[IS_OKIND], fs[FS_FPAR:], tab, fs[FS_PSTATE:FS_PSTATE + 1], rec,
                    work[:ADVANCE_FIXED + 2 * ne + m])
    return (status, fs[FS_T], fs[FS_FORCE], fs[FS_T_TARGET], ist[IS_K], ist[IS_NREC], ist[IS_FIRED],
            ist[IS_VALID])


@njit(cache=True, _nrt=False)
def _drive(fs, ist, q, v, e, g, acc, lam, pw, aux, out, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S,
           rows, rows2, use_min, orec, rule, okind, fpar, tab, pstate, rec, scratch):
    """drive_ticks' loop on unpacked arrays: no reference counting and no allocation per tick."""
    m = lg.shape[0]
    views = _advance_views(scratch, out, g.shape[0], m, pa)  # once per call, not per substep
    t = fs[FS_T]
    force = fs[FS_FORCE]
    h_max = fs[FS_H_MAX]
    tol = fs[FS_TOL]
    t_target = fs[FS_T_TARGET]
    phase_start = fs[FS_PHASE_START]
    k = ist[IS_K]
    n_max = ist[IS_N_MAX]
    period_ns = ist[IS_PERIOD_NS]
    force_dep = ist[IS_FORCE_DEP] != 0
    phase_class = ist[IS_PHASE_CLASS]
    nrec = ist[IS_NREC]
    valid = ist[IS_VALID]
    # what acc/pw hold for advance (EVAL_*): only evaluations made here count, under the current force
    own = EVAL_NONE
    status = DRIVE_TICKS_DONE
    resume = t < t_target  # the rest of a tick an event interrupted: no command, no sample
    while True:
        if resume:
            resume = False
            recheck = False
        else:
            if k >= n_max:
                status = DRIVE_TICKS_DONE
                break
            if nrec >= rec.shape[1]:
                status = DRIVE_FULL
                break
            command = open_loop_force(okind, fpar, tab, k, t, phase_class, phase_start, pstate)
            if valid == 0:
                evaluate(t, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, pw, aux)
                valid = 1
                own = EVAL_EXACT
            _record(rec[:, nrec], t, q, v, out, m, orec, command)
            nrec += 1
            k += 1
            t_target = (k * period_ns) * 1e-9
            recheck = command != force and force_dep
            if command != force:
                force = command
                valid = 0
                own = EVAL_NONE
        fired = -1
        while t < t_target:
            h_film = film_step(rule, q, v)
            if h_film < h_max:  # a fast approach through the film: a few short substeps, then look again
                target = _py_min(t_target, t + rule[FR_CHUNK] * h_film)
                n = max(1, math.ceil((target - t) / h_film - 1e-9))
            else:
                target = t_target
                n = max(1, math.ceil((t_target - t) / h_max - 1e-9))
            if recheck:
                evaluate(t, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, pw, aux)
                event_values(rows, rows2, use_min, q, v, lam, force, g)
                valid = 1
                own = EVAL_EXACT
                recheck = False
                for r in range(g.shape[0]):
                    if g[r] >= 0.0:
                        fired = -2
                        break
                if fired == -2:
                    break
            t, fired, own = _advance_inline(t, target, n, q, v, e, g, force, pa, flags, P, pg, L, lg, fj, fkind,
                                            fw, G, phi, c, S, rows, rows2, use_min, tol, out, views, own)
            valid = 1
            if fired >= 0:
                break
        if fired != -1:
            ist[IS_FIRED] = fired
            status = DRIVE_EVENT
            break
    fs[FS_T] = t
    fs[FS_FORCE] = force
    fs[FS_T_TARGET] = t_target
    ist[IS_K] = k
    ist[IS_NREC] = nrec
    ist[IS_VALID] = valid
    return status
