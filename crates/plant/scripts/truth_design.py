#!/usr/bin/env python3
"""How the simulated plant's default truth was chosen (numpy + scipy, independent of Rust).

Prints:
- D_true: the paper's D (Eq. 31) with the resonance 1 % lower, damping 0.0081, real pole
  4100 rad/s and the gain that keeps D_true(0) = D(0);
- the hysteresis truth (29 plays every 5 V, weights tapering 1.25 -> 0.75 of their mean,
  12.5 % of d_p) against the observer's 15-play PI of config/paper-actuator.toml: the error
  of the shipped PI and of a 15-play least-squares refit on the same thresholds, and the loop
  width at U_max / 2 that tests/physics.rs checks (2.98 % of d_p * 100 V).

Run: python3 crates/plant/scripts/truth_design.py   (pip install numpy scipy)
"""
import numpy as np
from scipy.optimize import nnls

DP = 0.690e-6          # m/V
ALPHA = 2.48019e-2     # C/m (observer's weights are in charge units)

# --- D_true -------------------------------------------------------------------------
d0 = 5.752e-3 * 3.06e4 * 3.07e8 / (3976 * 1.36e7)
wn = 0.99 * np.sqrt(1.36e7)
zeta = 0.0081
pole = 4100.0
a1, a0 = 2 * zeta * wn, wn ** 2
gain = d0 * pole * a0 / (3.06e4 * 3.07e8)
print(f"D(0) = {d0:.6f}; paper resonance {np.sqrt(1.36e7) / 2 / np.pi:.2f} Hz, "
      f"damping {54.37 / 2 / np.sqrt(1.36e7):.5f}")
print(f"D_true: gain {gain:.8g}, den [[1, {pole}], [1, {a1:.6g}, {a0:.6g}]], "
      f"resonance {wn / 2 / np.pi:.2f} Hz, damped {np.sqrt(a0 - a1 ** 2 / 4):.3f} rad/s")


# --- hysteresis ---------------------------------------------------------------------
def play(u, r):
    y = np.zeros_like(u)
    p = 0.0
    for k, x in enumerate(u):
        p = max(x - r, min(x + r, p))
        y[k] = p
    return y


def pi(u, rs, ws):
    return sum(w * play(u, r) for r, w in zip(rs, ws))


r_obs = np.arange(0, 150, 10.0)
w_obs = np.r_[1.505971e-8, [1.466855e-10] * 14] / ALPHA          # m/V

r_true = np.arange(5, 150, 5.0)
shape = 1.25 - 0.5 * (r_true - 5) / 140
w_true = shape / shape.sum() * 0.125 * DP


def truth(u):
    return (DP - w_true.sum()) * u + pi(u, r_true, w_true)


def sweep(amp):
    seg = [np.linspace(0, amp, 401), np.linspace(amp, 0, 401)[1:],
           np.linspace(0, 0.5 * amp, 201)[1:], np.linspace(0.5 * amp, 0.2 * amp, 101)[1:],
           np.linspace(0.2 * amp, 0.8 * amp, 201)[1:], np.linspace(0.8 * amp, 0, 301)[1:]]
    return np.concatenate(seg)


print(f"observer PI: non-linear share {w_obs[1:].sum() / DP:.4f}; "
      f"truth: {w_true.sum() / DP:.4f}")
for amp in [50, 100, 140]:
    u = sweep(amp)
    yt, yo = truth(u), pi(u, r_obs, w_obs)
    a = np.stack([play(u, r) for r in r_obs], 1)
    w_fit, _ = nnls(a, yt)
    scale = DP * amp
    up, down = u[:401], u[401:801][::-1]
    width_t = np.interp(amp / 2, down, yt[401:801][::-1]) - np.interp(amp / 2, up, yt[:401])
    width_o = np.interp(amp / 2, down, yo[401:801][::-1]) - np.interp(amp / 2, up, yo[:401])
    print(f"{amp:3d} V sweep: shipped PI error max {100 * abs(yt - yo).max() / scale:.3f} % "
          f"(rms {100 * np.sqrt(np.mean((yt - yo) ** 2)) / scale:.3f} %), 15-play refit "
          f"{100 * abs(yt - a @ w_fit).max() / scale:.3f} %; loop width at {amp / 2:.0f} V: "
          f"truth {100 * width_t / scale:.2f} %, observer {100 * width_o / scale:.2f} %")
