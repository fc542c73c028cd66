"""Independent float64 reference of LP (29) ("uncertain") and (6) ("conventional").

Plain numpy + scipy (HiGHS through scipy.optimize.linprog); nothing from
jaxgrasp is imported. Written from the paper's equations (Sec. II-IV, with the
readings of its typos that the README gives), to check the LP builder and solvers against,
and the "plain loop" of experiments/bench_mixed_batch.py.

Unlike the project's program, the LP is NOT collapsed over the REWS vertices:
every constraint row appears once per vertex w_vl, with the contact wrenches
w_c(l) = -G+ w_vl + E gamma of (7). The soft finger's |phi| terms of n_mu (18)
are exact: one auxiliary variable u_jl >= +-phi_jl per contact j and vertex l
(u enters every row where it appears with a non-negative coefficient on the
side of the bound, so u = |phi| at the optimum).

LP variables x = [gamma (nc r - 6), rho, u (nv nc; soft, uncertain only)];
min rho subject to, for every vertex l:

  normal    (29.5)  n_j . f_jl >= 0
  friction  (29.4)  a . w_jl - Dw_j (a . [n_j; 0]) N_l >= 0   for every row a of
                    V_eq,j (uncertain) or V_j (conventional, Dw = 0)
  torque    (29.2)  +-tau_kl + Dtau_kl <= rho tau_max,k       (Dtau = 0 conventional)
  with
    N_l      = sum_i m_i n_i . f_il + |c_i| u_il        (n_mu^T w_c, (18))
    m_i      = sqrt(1 + mu_i^2) (FPC), 1 + mu_i (soft); c_i = kappa_i - mu_i / mu_m
               (n_max / P°max = 2 sin(theta/2) / P°max = kappa_i, curvature)
    mu_i     = mu_eq,i of (19) ("equivalent") or mu_s ("original")
    Dw_j     = ||Xi_j G+ [0; I]||_2 P°max (FPC), ||Xi_j G+ [0 0; I n_j]||_2 P°max (soft)
    tau_kl   = sum_j J_j[:, k] . w_jl
    Dtau_kl  = sum_{j on k's finger} sqrt(1 + mu_MAX^2) pJ_jk n_j . f_jl + ||J_j[:, k]|| Dw_j N_l
    pJ_jk    = ||dJ_j[:, k]/dq J_j+||_2 P°max + P^F_max            (26)
    mu_MAX   = max(mu_s, mu_m) (soft), mu_s (FPC), original coefficients.

Friction pyramid (5): m facets with in-plane outward directions
d_k = cos((2k+1) pi/m) t1 + sin((2k+1) pi/m) t2 (edges at t1 rotated by 2 pi k/m);
FPC rows f_n - d_k . f_t / (mu cos(pi/m)) >= 0, soft rows (both signs s)
f_n - d_k . f_t / (mu cos(pi/m)) - s phi / mu_m >= 0.

Usage:  python experiments/numpy_reference.py [--signs] CASES.jsonl|CASE.json ...
        -> one JSON line {"name", "status", "rho"} per case
        (--signs: |phi| by sign enumeration, `reference_details`).
"""

from __future__ import annotations

import itertools
import json
import math
import sys

import numpy as np
from scipy.optimize import linprog

RANK_RTOL = 1e-9          # sigma_min(G) <= RANK_RTOL sigma_max(G): rank < 6
PARALLEL_TOL = 1e-3       # |n x +y| below this: default tangent from +x instead


# ----------------------------------------------------------------------------- input

def _default_tangent(n):
    c = np.cross(n, [0.0, 1.0, 0.0])
    if np.linalg.norm(c) < PARALLEL_TOL:
        c = np.cross(n, [1.0, 0.0, 0.0])
    return c / np.linalg.norm(c)


def _rews_vertices(rews):
    if "vertices" in rews:
        v = np.asarray(rews["vertices"], dtype=float).reshape(-1, 6)
        return v
    load = float(rews["load"])
    g = np.asarray(rews["gravity"], dtype=float)
    f = load * g / np.linalg.norm(g)
    half = np.asarray(rews["cm_deviation"], dtype=float)
    rows = [np.zeros(6)]
    for s in itertools.product((1.0, -1.0), repeat=3):
        r = np.asarray(s) * half
        rows.append(np.concatenate([f, np.cross(r, f)]))
    out = []
    for v in rows:
        if not any(np.allclose(v, k, rtol=0.0, atol=1e-12) for k in out):
            out.append(v)
    return np.array(out)


def _skew(p):
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _parse(case):
    model = case["contact_model"]
    if model not in ("fpc", "soft"):
        raise ValueError(f"contact_model {model!r}")
    soft = model == "soft"
    r = 4 if soft else 3
    contacts = case["contacts"]
    nc = len(contacts)
    tau_max = np.asarray(case["tau_max"], dtype=float)
    nq = tau_max.size
    d = {
        "soft": soft, "r": r, "nc": nc, "nq": nq, "tau_max": tau_max,
        "facets": int(case.get("facets", 8)),
        "mu_s": float(case["mu_s"]),
        "mu_m": float(case["mu_m"]) if case.get("mu_m") is not None else 0.0,
        "formulation": case.get("formulation", "uncertain"),
        "nmu": case.get("nmu_friction", "equivalent"),
        "p_obj": float(case.get("p_max_object", 0.0)),
        "p_fin": float(case.get("p_max_finger", 0.0)),
        "rews": _rews_vertices(case["rews"]),
    }
    if d["formulation"] not in ("uncertain", "conventional"):
        raise ValueError(f"formulation {d['formulation']!r}")
    if d["nmu"] not in ("equivalent", "original"):
        raise ValueError(f"nmu_friction {d['nmu']!r}")
    if soft and d["mu_m"] <= 0:
        raise ValueError("soft finger needs mu_m > 0")
    if d["mu_s"] <= 0 or d["p_obj"] < 0 or d["p_fin"] < 0 or np.any(tau_max <= 0):
        raise ValueError("mu_s > 0, P_max >= 0 and tau_max > 0 required")
    P = np.zeros((nc, 3)); N = np.zeros((nc, 3)); T = np.zeros((nc, 3))
    kappa = np.zeros(nc); finger = np.zeros(nc, dtype=int)
    J = np.zeros((nc, r, nq)); dJ = np.zeros((nc, 3, nq, nq))
    for j, c in enumerate(contacts):
        finger[j] = int(c["finger"])
        P[j] = c["position"]
        N[j] = c["normal"]
        T[j] = _default_tangent(N[j]) if c.get("tangent") is None else c["tangent"]
        kappa[j] = 0.0 if c.get("radius") is None else 1.0 / float(c["radius"])
        J[j] = np.asarray(c["jacobian"], dtype=float).reshape(r, nq)
        if c.get("jacobian_dq") is not None:
            dJ[j] = np.asarray(c["jacobian_dq"], dtype=float).reshape(3, nq, nq)
    for a in (P, N, T, J, dJ, d["rews"], tau_max):
        if not np.all(np.isfinite(a)):
            raise ValueError("non-finite input")
    # joints of each contact's finger: a joint belongs to a finger when it moves
    # one of that finger's contacts (non-zero Jacobian column or its q-derivative)
    moves = np.any(J != 0, axis=1) | np.any(dJ != 0, axis=(1, 3))          # (nc, nq)
    mask = np.zeros((nc, nq), dtype=bool)
    for j in range(nc):
        mask[j] = np.any(moves[finger == finger[j]], axis=0)
    d.update(P=P, N=N, T=T, kappa=kappa, finger=finger, J=J, dJ=dJ, mask=mask)
    return d


# ----------------------------------------------------------------------------- pieces

def grasp_matrix(P, N, soft):
    blocks = []
    for p, n in zip(P, N):
        if soft:
            g = np.zeros((6, 4))
            g[:3, :3] = np.eye(3)
            g[3:, :3] = _skew(p)
            g[3:, 3] = n
        else:
            g = np.vstack([np.eye(3), _skew(p)])
        blocks.append(g)
    return np.hstack(blocks)


def cone_rows(n, t1, mu, mu_m, m, soft):
    """Rows a of the linearised cone, a . w >= 0 inside; a . [n; 0] = 1."""
    t2 = np.cross(n, t1)
    rows = []
    for k in range(m):
        ang = (2 * k + 1) * math.pi / m
        dk = math.cos(ang) * t1 + math.sin(ang) * t2
        a = n - dk / (mu * math.cos(math.pi / m))
        if soft:
            for s in (1.0, -1.0):
                rows.append(np.concatenate([a, [-s / mu_m]]))
        else:
            rows.append(a)
    return np.array(rows)


# ----------------------------------------------------------------------------- LP

def _result(status, rho=None, **extra):
    out = {"status": status, "rho": None if rho is None else float(rho)}
    out.update(extra)
    return out


def reference(case: dict, abs_phi: str = "aux") -> dict:
    """{"status", "rho"} of LP (29)/(6) for one decoded JSON grasp case
    (rho None unless the LP was solved to optimality; abs_phi: `reference_details`)."""
    res = reference_details(case, abs_phi)
    return {"status": res["status"], "rho": res["rho"]}


def reference_details(case: dict, abs_phi: str = "aux") -> dict:
    """reference() plus "error" (why, where not solved), "rows" (LP rows),
    "gamma" and "internal_wrenches" (nc x r, E gamma*) where optimal.

    abs_phi: how the soft finger's |phi| terms are made linear: "aux" (one
    variable u >= +-phi per contact and vertex) or "signs" (every row that
    holds them once per sign pattern s in {+-1}^nc, with s_j phi_j in place
    of |phi_j|: the same LP as the project's builder, uncollapsed)."""
    if abs_phi not in ("aux", "signs"):
        raise ValueError(f"abs_phi: expected 'aux' or 'signs', got {abs_phi!r}")
    try:
        d = _parse(case)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        return _result("invalid_input", error=str(e))
    soft, r, nc, nq = d["soft"], d["r"], d["nc"], d["nq"]
    P, N, T, kappa, J, dJ, mask = d["P"], d["N"], d["T"], d["kappa"], d["J"], d["dJ"], d["mask"]
    uncertain = d["formulation"] == "uncertain"
    p_obj, p_fin = d["p_obj"], d["p_fin"]
    mu_s, mu_m, m = d["mu_s"], d["mu_m"], d["facets"]
    W = d["rews"]
    nv = W.shape[0]

    # ---- invalid input
    if nc * r <= 6:
        return _result("invalid_input", error="no internal forces (nc r <= 6)")
    if np.any(p_obj * kappa >= 2.0):
        return _result("invalid_input", error="P°max >= 2 rad (9)")
    G = grasp_matrix(P, N, soft)
    U, s, Vt = np.linalg.svd(G)
    if s[-1] <= RANK_RTOL * s[0]:
        return _result("invalid_input", error="grasp matrix rank < 6")
    E = Vt[6:].T                                  # orthonormal basis of null(G)
    Gp = np.linalg.pinv(G)                        # (nc r, 6)
    ng = E.shape[1]

    # ---- (9), (19): equivalent friction
    theta = 2.0 * np.arcsin(p_obj * kappa / 2.0) if uncertain else np.zeros(nc)
    if uncertain and np.any(math.atan(mu_s) <= theta):
        return _result("friction_infeasible", error="mu_eq <= 0 (19)")
    mu_eq = np.tan(math.atan(mu_s) - theta)
    mu_m_eq = np.cos(theta) * mu_m

    # ---- margins (18), (26), (28)
    dw = np.zeros(nc)
    pJ = np.zeros((nc, nq))
    coef_f = np.zeros(nc)        # m_i of n_mu (force part, times n_i . f_i)
    coef_phi = np.zeros(nc)      # |c_i| of n_mu (times |phi_i|)
    if uncertain:
        mu_n = mu_eq if d["nmu"] == "equivalent" else np.full(nc, mu_s)
        for j in range(nc):
            blk = Gp[j * r:(j + 1) * r, 3:6]                      # Xi_j G+ [0; I]
            if soft:
                blk = np.hstack([blk, blk @ N[j][:, None]])       # Xi_j G+ [0 0; I n_j]
            dw[j] = np.linalg.norm(blk, 2) * p_obj
            Jp = np.linalg.pinv(J[j, :3, :])                      # (nq, 3)
            for k in range(nq):
                pJ[j, k] = np.linalg.norm(dJ[j][:, k, :] @ Jp, 2) * p_obj + p_fin
        if soft:
            coef_f = 1.0 + mu_n
            coef_phi = np.abs(kappa - mu_n / mu_m)
        else:
            coef_f = np.sqrt(1.0 + mu_n ** 2)
        mu_max = max(mu_s, mu_m) if soft else mu_s
        alpha = math.sqrt(1.0 + mu_max ** 2)

    # ---- variables
    use_u = soft and uncertain and abs_phi == "aux"
    use_signs = soft and uncertain and abs_phi == "signs"
    patterns = list(itertools.product((1.0, -1.0), repeat=nc)) if use_signs else []
    n_u = nv * nc if use_u else 0
    nx = ng + 1 + n_u
    i_rho = ng

    def u_index(l, j):
        return ng + 1 + l * nc + j

    A_rows, b_rows = [], []
    vertex = {}  # the current vertex l and its contact wrenches (the loop below)

    def add(coef_gamma, const, extra=None, rho=0.0):
        """Row  coef_gamma . gamma + const + sum_j v_j |phi_j| + rho_coef rho <= 0
        for extra = [(j, v_j)]: |phi_j| as u_jl, or once per sign pattern."""
        for signs in (patterns if extra and use_signs else [None]):
            row = np.zeros(nx)
            row[:ng] = coef_gamma
            row[i_rho] = rho
            offset = 0.0
            for j, val in extra or ():
                if signs is None:
                    row[u_index(vertex["l"], j)] += val
                else:
                    phc, phg = vertex["wc"][j][0][3], vertex["wc"][j][1][3, :]
                    row[:ng] += val * signs[j] * phg
                    offset += val * signs[j] * phc
            A_rows.append(row)
            b_rows.append(-(const + offset))

    cones = []
    for j in range(nc):
        if uncertain:
            cones.append(cone_rows(N[j], T[j], mu_eq[j], mu_m_eq[j], m, soft))
        else:
            cones.append(cone_rows(N[j], T[j], mu_s, mu_m, m, soft))
    nbar = [np.concatenate([N[j], [0.0]]) if soft else N[j] for j in range(nc)]

    for l in range(nv):
        w0 = -Gp @ W[l]                                    # (nc r,)
        # w_j = w0_j + E_j gamma, as (constant, gamma coefficients)
        wc = [(w0[j * r:(j + 1) * r], E[j * r:(j + 1) * r, :]) for j in range(nc)]
        vertex.update(l=l, wc=wc)
        fn = [(N[j] @ wc[j][0][:3], N[j] @ wc[j][1][:3, :]) for j in range(nc)]
        # N_l = sum_i m_i n_i . f_i + |c_i| u_i
        if uncertain:
            Nl_c = sum(coef_f[j] * fn[j][0] for j in range(nc))
            Nl_g = sum(coef_f[j] * fn[j][1] for j in range(nc))
            Nl_u = [(j, coef_phi[j]) for j in range(nc)] if (use_u or use_signs) else []
        # normal rows: -n.f <= 0
        for j in range(nc):
            add(-fn[j][1], -fn[j][0])
        # friction rows: -a.w + dw (a.nbar) N <= 0
        for j in range(nc):
            for a in cones[j]:
                cg = -(a @ wc[j][1])
                cc = -(a @ wc[j][0])
                extra = None
                if uncertain and dw[j] != 0.0:
                    sh = dw[j] * (a @ nbar[j])
                    cg = cg + sh * Nl_g
                    cc = cc + sh * Nl_c
                    extra = [(i, sh * v) for i, v in Nl_u]
                add(cg, cc, extra)
        # u >= +-phi
        if use_u:
            for j in range(nc):
                phc, phg = wc[j][0][3], wc[j][1][3, :]
                for sign in (1.0, -1.0):  # sign phi_jl - u_jl <= 0
                    row = np.zeros(nx)
                    row[:ng], row[u_index(l, j)] = sign * phg, -1.0
                    A_rows.append(row)
                    b_rows.append(-sign * phc)
        # torque rows: +-tau_k + margin_k - rho tau_max_k <= 0
        for k in range(nq):
            tc = sum(J[j][:, k] @ wc[j][0] for j in range(nc))
            tg = sum(J[j][:, k] @ wc[j][1] for j in range(nc))
            mc, mg, mu_terms = 0.0, np.zeros(ng), []
            if uncertain:
                for j in range(nc):
                    if not mask[j, k]:
                        continue
                    a1 = alpha * pJ[j, k]
                    a2 = np.linalg.norm(J[j][:, k]) * dw[j]
                    mc = mc + a1 * fn[j][0] + a2 * Nl_c
                    mg = mg + a1 * fn[j][1] + a2 * Nl_g
                    mu_terms += [(i, a2 * v) for i, v in Nl_u]
            for sign in (1.0, -1.0):
                add(sign * tg + mg, sign * tc + mc, mu_terms or None, rho=-d["tau_max"][k])

    A = np.array(A_rows)
    b = np.array(b_rows)
    c = np.zeros(nx)
    c[i_rho] = 1.0
    res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * nx, method="highs")
    if res.status == 2:
        return _result("friction_infeasible", rows=int(A.shape[0]))
    if res.status != 0:
        return _result("not_converged", error=res.message)
    rho = float(res.x[i_rho])
    return _result("graspable" if rho <= 1.0 else "cannot_grasp", rho, rows=int(A.shape[0]),
                   gamma=res.x[:ng].tolist(),
                   internal_wrenches=(E @ res.x[:ng]).reshape(nc, r).tolist())


def reference_file(path, abs_phi: str = "aux") -> list[dict]:
    """reference() of every case of a .json (one case) or .jsonl (one per line) file."""
    with open(path) as f:
        text = f.read()
    if str(path).endswith(".jsonl"):
        cases = [json.loads(line) for line in text.splitlines() if line.strip()]
    else:
        cases = [json.loads(text)]
    out = []
    for case in cases:
        res = reference(case, abs_phi)
        res["name"] = case.get("name") if isinstance(case, dict) else None
        out.append(res)
    return out


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    abs_phi = "aux"
    if "--signs" in argv:
        argv.remove("--signs")
        abs_phi = "signs"
    if not argv:
        print(__doc__.split("Usage:")[1].strip(), file=sys.stderr)
        return 2
    for path in argv:
        for res in reference_file(path, abs_phi):
            print(json.dumps({"name": res["name"], "status": res["status"], "rho": res["rho"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
