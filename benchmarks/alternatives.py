"""The usual alternatives to the testbed's loop, on the same Example 2 closed loop.

1. ``solve_ivp_closed_loop``: controller, observer, adaptive laws, filters and plant written as
   one ODE right-hand side and integrated by ``scipy.integrate.solve_ivp`` (RK45).  In continuous
   time the inverse and the hysteresis cancel exactly (Lemma 1: H(H^I(u_d)) = u_d), and their
   states cannot be written as an explicit ODE anyway (v' needs u̇_d), so this model applies
   u = u_d, as the paper's analysis does.
2. ``PythonLoop``: the sampled-data loop with the controller and the inverse written agent by
   agent in plain Python (math module), on the same MuJoCo plant.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from arms.plants.analytic import robot_arm_rhs
from arms.simulate import arm_params, initial_conditions, make_plant
from controllers import backstepping as bs
from controllers.observer import observer_rhs


def solve_ivp_closed_loop(scn, rtol: float, atol: float | None = None) -> dict:
    """Integrate the continuous closed loop of Example 2; returns time, outputs, wall time."""
    cp = scn.controller()
    arm = arm_params(scn)
    N, n = cp.n_agents, cp.order
    p, p1 = cp.psi.nodes, cp.phi.nodes
    T = scn["simulation.duration"]
    x0, W0, M10, D10 = initial_conditions(scn, N)
    xhat0 = np.zeros((N, n))
    y00, y0d0 = (v[0] for v in scn.leader(np.array([0.0])))
    s0 = bs.initial_state(cp, xhat0, W0, M10, D10, x0[:, 0], x0[:, 0], xhat0[:, 1], y00, y0d0)
    sizes = [N * n, N * n, N * n * p, N * p1, N, N * (n - 1)]
    offs = np.cumsum([0, *sizes])
    dv = cp._derived
    f_gain = [cp.w1_gain] + [cp.gain[k] for k in range(1, n)]
    f_sigma = [cp.w1_sigma] + [cp.sigma[k] for k in range(1, n)]

    def unpack(Z):
        parts = [Z[offs[i] : offs[i + 1]] for i in range(6)]
        return (
            parts[0].reshape(N, n),
            parts[1].reshape(N, n),
            parts[2].reshape(N, n, p),
            parts[3].reshape(N, p1),
            parts[4],
            parts[5].reshape(N, n - 1),
        )

    def rhs(t, Z):
        x, xhat, W, M1, D1, abar = unpack(Z)
        y = x[:, 0]
        y0, y0d = (v[0] for v in scn.leader(np.array([t])))
        s = bs.ControllerState(xhat, W, M1, D1, abar)
        u_d, info, psi, phi, th1, _ = bs._laws(cp, s, y, y, xhat[:, 1], y0, y0d, init=False)
        z, db = info.z, dv["db"]
        dM1 = cp.gain[0] * ((db * z[:, 0])[:, None] * phi - cp.sigma[0] * M1)  # (23)
        dD1 = cp.eta1 * (db * z[:, 0] * th1 - cp.gamma1 * D1)  # (24)
        dW = np.empty_like(W)
        for k in range(n):
            drive = (y - xhat[:, 0]) if k == 0 else z[:, k]
            dW[:, k] = f_gain[k] * (drive[:, None] * psi - f_sigma[k] * W[:, k])  # (29), (41)
        dxhat = observer_rhs(xhat, info.nn, u_d, y, dv["l"])  # (12)
        dx = robot_arm_rhs(t, x, u_d, arm)  # (49) with u = u_d (Lemma 1)
        return np.concatenate([dx.ravel(), dxhat.ravel(), dW.ravel(), dM1.ravel(), dD1, info.abar_dot.ravel()])

    Z0 = np.concatenate([x0.ravel(), xhat0.ravel(), s0.W.ravel(), s0.M1.ravel(), s0.Delta1, s0.abar.ravel()])
    t_eval = np.arange(int(round(T / scn["simulation.dt"]))) * scn["simulation.dt"]
    start = time.perf_counter()
    sol = solve_ivp(
        rhs, (0.0, T), Z0, method="RK45", rtol=rtol, atol=atol if atol is not None else rtol * 1e-3, t_eval=t_eval
    )
    wall = time.perf_counter() - start
    ok = bool(sol.success) and bool(np.all(np.isfinite(sol.y)))  # RK45 reports instead of raising
    y = sol.y[: N * n].reshape(N, n, -1)[:, 0, :].T if ok else None
    return {"time": sol.t, "y": y, "wall": wall, "success": ok, "nfev": int(sol.nfev), "message": sol.message}


class PythonLoop:
    """Sampled-data loop with the controller and inverse written per agent in plain Python."""

    def __init__(self, scn):
        self.scn = scn
        self.cp = scn.controller()
        self.hp = scn.hysteresis()

    def run(self, kind: str = "mujoco") -> dict:
        scn, cp, hp = self.scn, self.cp, self.hp
        N, n = cp.n_agents, cp.order
        dt = scn["simulation.dt"]
        K = int(round(scn["simulation.duration"] / dt))
        plant = make_plant(scn, kind)
        x0, W0, M10, D10 = initial_conditions(scn, N)
        plant.reset(x0)
        Y0, Y0D = scn.leader(np.arange(K) * dt)
        y = plant.output()
        s = bs.initial_state(cp, np.zeros((N, n)), W0, M10, D10, y, y, np.zeros(N), Y0[0], Y0D[0])
        xhat, W, M1, D1, abar = (np.array(a).tolist() for a in s)
        A = cp.graph.adjacency.tolist()
        b = cp.graph.pinning.tolist()
        nbrs = [[j for j in range(N) if A[i][j] > 0] for i in range(N)]
        db = [sum(A[i]) + b[i] for i in range(N)]
        c_psi, c_phi = cp.psi.centres.tolist(), cp.phi.centres.tolist()
        w2psi = cp.psi.width**2
        dvd = cp._derived
        fM, fD, fW, fA = dvd["f_M1"], dvd["f_D1"], dvd["f_W"], dvd["f_abar"]
        Ad, Bd = dvd["Ad_T"].T.tolist(), dvd["Bd_T"].T.tolist()
        a_h, b_h = math.sqrt(hp.beta + hp.chi), math.sqrt(hp.beta - hp.chi)
        inv_th, inv_v = [0.0] * N, [0.0] * N
        out_y = np.empty((K, N))
        rho, tau, lg, eps = cp.rho, cp.tau, cp.l_gain, cp.eps
        start = time.perf_counter()
        for k in range(K):
            yv = plant.output().tolist()
            y0, y0d = float(Y0[k]), float(Y0D[k])
            x2 = [xhat[j][1] for j in range(N)]
            u = [0.0] * N
            for i in range(N):
                yi = yv[i]
                psi = [math.exp(-((yi - c) ** 2) / w2psi) for c in c_psi]
                ybar = [yi] + [yv[j] for j in nbrs[i]]
                w2 = cp.phi.width**2 * len(ybar)
                phi = [math.exp(-sum((q - c) ** 2 for q in ybar) / w2) for c in c_phi]
                nn = [sum(W[i][kk][j] * psi[j] for j in range(len(psi))) for kk in range(n)]
                z1 = sum(A[i][j] * (yi - yv[j]) for j in nbrs[i]) + b[i] * (yi - y0)
                th1 = math.tanh(z1 / eps)
                a1 = (
                    (-(rho[0] + 0.5 * (1 + db[i])) * z1 + sum(A[i][j] * x2[j] for j in nbrs[i]) + b[i] * y0d) / db[i]
                    - sum(M1[i][j] * phi[j] for j in range(len(phi)))
                    - D1[i] * th1
                )
                ad1 = (a1 - abar[i][0]) / tau[0]
                z2 = xhat[i][1] - abar[i][0]
                ud = -rho[1] * z2 - db[i] * z1 - nn[1] + ad1 + lg[1] * (xhat[i][0] - yi)
                err = yi - xhat[i][0]
                M1[i] = [fM[0] * M1[i][j] + fM[1] * db[i] * z1 * phi[j] for j in range(len(phi))]
                D1[i] = fD[0] * D1[i] + fD[1] * db[i] * z1 * th1
                W[i][0] = [fW[0][0] * W[i][0][j] + fW[0][1] * err * psi[j] for j in range(len(psi))]
                W[i][1] = [fW[1][0] * W[i][1][j] + fW[1][1] * z2 * psi[j] for j in range(len(psi))]
                abar[i][0] = fA[0][0] * abar[i][0] + fA[0][1] * a1
                wv = [nn[0] + lg[0] * yi, nn[1] + lg[1] * yi + ud]
                xhat[i] = [sum(Ad[r][c] * xhat[i][c] + Bd[r][c] * wv[c] for c in range(n)) for r in range(n)]
                # exact inverse and hysteresis, scalar Newton (m = 2)
                th, vp = inv_th[i], inv_v[i]
                du = ud - (hp.rho1 * vp + hp.rho2 * th)
                sgn = -1.0 if du < 0 else 1.0
                dvv = 0.0
                for _ in range(60):
                    t2 = _flow(th, dvv, a_h, b_h)
                    r = hp.rho1 * dvv + hp.rho2 * (t2 - th) - du
                    f = 1.0 - sgn * hp.beta * abs(t2) * t2 - hp.chi * t2 * t2
                    dvv -= r / (hp.rho1 + hp.rho2 * f)
                    if abs(r) <= 1e-15 * (abs(ud) + abs(du) + 1.0):
                        break
                inv_th[i] = _flow(th, dvv, a_h, b_h)
                inv_v[i] = vp + dvv
                u[i] = hp.rho1 * inv_v[i] + hp.rho2 * inv_th[i]
            out_y[k] = yv
            plant.step(np.array(u), k * dt, dt)
        wall = time.perf_counter() - start
        return {"y": out_y, "wall": wall, "steps": K}


def _flow(theta0, dv, a, b):
    s = -1.0 if dv < 0 else 1.0
    th, mag = s * theta0, abs(dv)
    q = b * max(-th, 0.0)
    dv_star = math.atan(q) / b
    if mag < dv_star:
        tb = math.tan(b * mag)
        return s * min((tb - q) / (1.0 + q * tb) / b, 0.0)
    w = min(max(a * max(th, 0.0), 0.0), 1.0)
    t = math.tanh(a * (mag - dv_star))
    return s * (t + w) / (1.0 + w * t) / a
