#!/usr/bin/env python3
"""The conventional Kalman filter of SelfCalibration's update, in plain float64 Python.

An independent reference for the U-D (Bierman) form in crates/observer/src/calibration.rs
(test `the_ud_update_equals_the_conventional_kalman_filter`): the same case, written from the
equations of docs/self-calibration.md with the covariance as a full matrix:

    P_ww <- P_ww + N q_w            random walk, q = p0 * block_s / memory_s, one parameter
                                    per update in turn (w = k mod N)
    P_wj, P_jw <- f P_wj, f P_jw    f = sqrt(p0_w / P_ww) if P_ww > p0_w (cap at the prior)
    s = 1 + x' P x,  e = clip(y - theta' x, +/-3 sqrt(s))
    theta <- theta + P x e / s      (no parameter reaches a bound in this case: the
                                    projection into the bounds is tested apart)
    P <- P - P x x' P / s

Run: python3 crates/observer/tests/reference/calibration_kf.py (prints the Rust constants).
"""
import math

N = 5  # 2 plays (linear, one non-linear), 2 lags, the leakage
HALF = [0.1, 0.3, 0.12, 0.12, 0.75]  # linear_bound, play_bound, lag_bound x2, leakage half-range
LO = [-0.1, -0.3, -0.12, -0.12, -0.5]
HI = [0.1, 0.3, 0.12, 0.12, 1.0]
P0 = [h * h for h in HALF]
BLOCK_S, MEMORY_S = 1e-3, 0.05
Q = [p * BLOCK_S / MEMORY_S for p in P0]
TRUTH = [0.03, -0.1, 0.05, -0.02, 0.3]
UPDATES = 200


def regressors(k):
    """x_i(k); the leakage's is 0 for the first 100 updates (the cap at the prior acts)."""
    x = [math.sin(0.7 * (k + 1) * (i + 1) + 0.3 * i) * (1.0 + i) for i in range(N)]
    if k < 100:
        x[4] = 0.0
    return x


def measurement(x, k):
    return sum(t * xi for t, xi in zip(TRUTH, x)) + 0.5 * math.sin(1.3 * k + 0.1)


def main():
    theta = [0.0] * N
    p = [[P0[i] if i == j else 0.0 for j in range(N)] for i in range(N)]
    clipped = 0
    bounded = 0
    for k in range(UPDATES):
        x = regressors(k)
        y = measurement(x, k)
        w = k % N
        p[w][w] += N * Q[w]
        f = [1.0] * N
        if p[w][w] > P0[w]:
            f[w] = math.sqrt(P0[w] / p[w][w])
        p = [[p[i][j] * f[i] * f[j] for j in range(N)] for i in range(N)]
        px = [sum(p[i][j] * x[j] for j in range(N)) for i in range(N)]
        s = 1.0 + sum(x[i] * px[i] for i in range(N))
        e = y - sum(theta[i] * x[i] for i in range(N))
        limit = 3.0 * math.sqrt(s)
        if abs(e) > limit:
            clipped += 1
        e = max(-limit, min(limit, e))
        theta = [theta[i] + px[i] * e / s for i in range(N)]
        if any(not LO[i] <= theta[i] <= HI[i] for i in range(N)):
            bounded += 1
        theta = [max(LO[i], min(HI[i], theta[i])) for i in range(N)]
        p = [[p[i][j] - px[i] * px[j] / s for j in range(N)] for i in range(N)]
    print(f"// {UPDATES} updates, {clipped} innovations clipped, {bounded} past a bound")
    print("const THETA: [f64; 5] = [" + ", ".join(repr(t) for t in theta) + "];")
    print("const P: [[f64; 5]; 5] = [")
    for row in p:
        print("    [" + ", ".join(repr(v) for v in row) + "],")
    print("];")


if __name__ == "__main__":
    main()
