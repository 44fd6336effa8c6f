#!/usr/bin/env python3
"""Independent reference numbers for crates/control/tests/closed_loop.rs (numpy + scipy only).

The paper's plant G = d_p D(s) (docs/model.md section 2) discretised by ZOH at Ts = 50 us, the
paper's K (Eq. 40, V/m) bilinear-mapped root by root (plain Tustin, or prewarped at
3688 rad/s), run as scipy second-order sections, with the timing contract of
docs/observer-spec.md: at tick k the DAQ samples y(t_k-) = C x[k] + D w[k-1], writes w[k];
the controller at tick k computes w[k+1], which an output stage clamps to 150 V and
slew-limits to 2e5 V/s * Ts = 10 V per tick.

Prints, per step and method: overshoot, 2 % settling time, max relative error after
0.5 s, peak |U| per um of reference; and the notch natural frequency of K(z).
"""
import numpy as np
import scipy.signal as sg

TS = 50e-6
D_P = 0.690e-6
DN = 5.752e-3 * np.polymul([1, 3.06e4], [1, -1.95e4, 3.07e8])
DD = np.polymul([1, 3976], [1, 54.37, 1.36e7])
KN = 163e6 * np.polymul(np.polymul([1, 8e4], [1, 3876]), [1, 54, 1.36e7])
KD = np.polymul(np.polymul(np.polymul([1, 5e4], [1, 4137]), [1, 0.001]), [1, 519, 1.4e7])


def bilinear_constant(method):
    if method == "tustin-prewarp":
        w = 3688.0
        return w / np.tan(w * TS / 2)
    return 2 / TS


def k_discrete(method):
    z, p, k = sg.tf2zpk(KN, KD)
    c = bilinear_constant(method)
    zz = np.append((c + z) / (c - z), -np.ones(len(p) - len(z)))
    pz = (c + p) / (c - p)
    kz = (k * np.prod(c - z) / np.prod(c - p)).real
    return zz, pz, kz


def simulate(r, method, n=12000, umax=150.0, slew_step=10.0):
    a, b, c, d = sg.tf2ss(D_P * DN, DD)
    ad, bd, cd, dd, _ = sg.cont2discrete((a, b, c, d), TS, "zoh")
    sos = sg.zpk2sos(*k_discrete(method))
    zi = np.zeros((sos.shape[0], 2))
    x = np.zeros((ad.shape[0], 1))
    w_held = 0.0  # held over the interval that ends at this sample
    w_next = 0.0  # computed last tick, written now
    ys, ws = [], []
    for _ in range(n):
        y = (cd @ x).item() + dd.item() * w_held
        w = w_next
        x = ad @ x + bd * w
        w_held = w
        ys.append(y)
        ws.append(w)
        u, zi = sg.sosfilt(sos, [r - y], zi=zi)
        u = float(np.clip(u[0], -umax, umax))
        w_next = float(np.clip(u, w - slew_step, w + slew_step))
    return np.array(ys), np.array(ws)


def metrics(y, w, r):
    out = np.where(np.abs(y - r) > 0.02 * r)[0]
    settle = (out[-1] + 1) * TS if len(out) else 0.0
    return {
        "overshoot": (y.max() - r) / r,
        "settling_ms": settle * 1e3,
        "static_error": np.abs(y[int(0.5 / TS):] - r).max() / r,
        "peak_v_per_um": np.abs(w).max() / (r * 1e6),
    }


def notch(method):
    zc = np.roots([1, 54, 1.36e7])
    zc = zc[zc.imag > 0][0]
    c = bilinear_constant(method)
    s = np.log((c + zc) / (c - zc)) / TS
    return abs(zc), abs(s)


if __name__ == "__main__":
    for method in ["tustin-prewarp", "tustin"]:
        for r in [1e-6, 5e-6]:
            y, w = simulate(r, method)
            print(method, f"{r * 1e6:g} um", {k: float(f"{v:.6g}") for k, v in metrics(y, w, r).items()})
        wc, wd = notch(method)
        print(method, f"notch: continuous {wc:.4f} rad/s, discrete {wd:.4f} rad/s ({wd - wc:+.4f})")
