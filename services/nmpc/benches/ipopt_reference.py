#!/usr/bin/env python3
"""CasADi + Ipopt reference for the NMPC benchmark (`benches/solve.rs` calls it).

Usage: ipopt_reference.py INSTANCES.json

INSTANCES.json: {"cutoff": d_c or null, "instances": [instance, ...]} with each instance in
the format of `safenav nmpc solve --instance` (N, x0, xr, ur, obstacles, constraint, and
optionally guess_U, the initial controls). The same problem as the Rust solver's:
unicycle, explicit Euler, dt = 0.1 s; objective
  sum_{k=1..N} |x_k - xr_k|^2_A + sum_{k=0..N-1} |u_k - ur_k|^2_B + lambda sum_{k=1..N} sum_i phi(d_ik)
with A = diag(1, 1, 0.1), B = diag(0.1, 0.5), lambda = 60, phi(d) = (1/(d+0.1))^2 + 10 e^-d
(with a C1 cutoff at d_c when "cutoff" is a number: phi(d) - phi(d_c) - phi'(d_c)(d - d_c)
below d_c, 0 beyond); d_ik = |p_k - (c_i + v_i k dt)| - r_i; constraints d_ik >= 0.5 (hard),
0 <= x <= 4, -2 <= y <= 2, |v| <= 0.15, |omega| <= 0.8. Multiple shooting (states and
controls as variables), started from the roll-out of guess_U (or ur). Ipopt with tol 1e-10.

Prints {"results": [{"status", "objective", "iterations", "solve_time_ms"}, ...]} on stdout;
solve_time_ms is Ipopt's own wall time (t_wall_total), building the problem excluded.
"""

import json
import math
import sys
import time

import casadi as ca

DT = 0.1
A = (1.0, 1.0, 0.1)
B = (0.1, 0.5)
LAMBDA = 60.0
D_SAFE = 0.5
X_MIN, X_MAX, Y_MIN, Y_MAX = 0.0, 4.0, -2.0, 2.0
V_MAX, W_MAX = 0.15, 0.8


def phi(d):
    return (1.0 / (d + 0.1)) ** 2 + 10.0 * ca.exp(-d)


def dphi(d):
    return -2.0 / (d + 0.1) ** 3 - 10.0 * math.exp(-d)


def potential(d, cutoff):
    if cutoff is None:
        return phi(d)
    fc = (1.0 / (cutoff + 0.1)) ** 2 + 10.0 * math.exp(-cutoff)
    gc = dphi(cutoff)
    return ca.if_else(d < cutoff, phi(d) - fc - gc * (d - cutoff), 0.0)


def rollout(x0, us):
    xs = [list(x0)]
    for v, w in us:
        x, y, th = xs[-1]
        xs.append([x + v * math.cos(th) * DT, y + v * math.sin(th) * DT, th + w * DT])
    return xs


def solve(inst, cutoff):
    n = inst["N"]
    x0 = inst["x0"]
    xr = inst["xr"]
    ur = inst["ur"]
    obstacles = inst.get("obstacles", [])
    guess = inst.get("guess_U") or ur
    guess = [[max(-V_MAX, min(V_MAX, v)), max(-W_MAX, min(W_MAX, w))] for v, w in guess]
    hard = inst.get("constraint", "hard") == "hard"

    opti = ca.Opti()
    X = opti.variable(3, n + 1)
    U = opti.variable(2, n)
    opti.subject_to(X[:, 0] == ca.DM(x0))
    cost = 0
    for k in range(n):
        xk, uk = X[:, k], U[:, k]
        nxt = ca.vertcat(xk[0] + uk[0] * ca.cos(xk[2]) * DT, xk[1] + uk[0] * ca.sin(xk[2]) * DT, xk[2] + uk[1] * DT)
        opti.subject_to(X[:, k + 1] == nxt)
        opti.subject_to(opti.bounded(-V_MAX, uk[0], V_MAX))
        opti.subject_to(opti.bounded(-W_MAX, uk[1], W_MAX))
        cost += B[0] * (uk[0] - ur[k][0]) ** 2 + B[1] * (uk[1] - ur[k][1]) ** 2
    for k in range(1, n + 1):
        xk = X[:, k]
        cost += sum(A[j] * (xk[j] - xr[k][j]) ** 2 for j in range(3))
        opti.subject_to(opti.bounded(X_MIN, xk[0], X_MAX))
        opti.subject_to(opti.bounded(Y_MIN, xk[1], Y_MAX))
        for o in obstacles:
            cx = o["c"][0] + o["v"][0] * k * DT
            cy = o["c"][1] + o["v"][1] * k * DT
            d = ca.sqrt((xk[0] - cx) ** 2 + (xk[1] - cy) ** 2) - o["r"]
            cost += LAMBDA * potential(d, cutoff)
            if hard:
                opti.subject_to(d >= D_SAFE)
    opti.minimize(cost)
    xs = rollout(x0, guess)
    opti.set_initial(X, ca.DM(xs).T)
    opti.set_initial(U, ca.DM(guess).T)
    opti.solver("ipopt", {"print_time": False}, {"tol": 1e-10, "print_level": 0, "max_iter": 3000, "sb": "yes"})
    start = time.perf_counter()
    try:
        sol = opti.solve()
        stats = sol.stats()
        objective = float(sol.value(cost))
        status = "solved"
    except RuntimeError:
        stats = opti.stats()
        objective = float(opti.debug.value(cost))
        status = stats.get("return_status", "failed")
    wall = time.perf_counter() - start
    return {
        "status": status,
        "objective": objective,
        "iterations": int(stats.get("iter_count", -1)),
        "solve_time_ms": 1e3 * float(stats.get("t_wall_total", wall)),
    }


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: ipopt_reference.py INSTANCES.json")
    with open(sys.argv[1]) as f:
        data = json.load(f)
    cutoff = data.get("cutoff")
    results = [solve(inst, cutoff) for inst in data["instances"]]
    json.dump({"results": results}, sys.stdout)


if __name__ == "__main__":
    main()
