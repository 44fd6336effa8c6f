#!/usr/bin/env python3
"""Independent reference for `selfsense-synth`: mixed-sensitivity H-infinity with python-control + slycot.

Run by hand (not in CI):

    python3 scripts/synth/reference.py            # creates scripts/synth/.venv on first run

The plant G = d_p D(s) and the paper's K are read from config/paper-actuator.toml; the
weights are the paper's Eq. 39 (and the other set below). It solves three problems with
python-control's `augw` and slycot's `sb10ad` (gamma iteration)
and `sb10fd` (controller at a fixed gamma), and writes tests/golden/synth/reference.json:

1. "paper": the paper's plant G = d_p D(s) (um/V) with the paper's weights W1, W2 (Eq. 39);
2. "paper_plant_other_weights": the same G with a faster performance weight and a softer
   control weight (gamma is then set by the dynamics, not by the DC gain);
3. "minimum_phase_plant": D(s) with its right-half-plane zeros reflected to the left half
   plane (s^2 + 1.95e4 s + 3.07e8), with the weights of problem 2;
4. "unstable_plant": -2e3 (s - 2e4) / ((s - 100)(s + 3e3)), weights of problem 2: exercises
   the Y Riccati equation and the coupling condition, which a stable plant leaves idle.

For each problem: gamma_opt (sb10ad), the optimal controller, and the central controller at
gamma_ref = 1.1 gamma_opt (sb10fd) with the closed-loop |S|, |KS|, |T| and the mixed norm
sqrt(|W1 S|^2 + |W2 KS|^2) on a log grid. It also evaluates the mixed norm of the paper's
printed K (Eq. 40), with G = d_p D and with G = D (d_p left out).
"""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
VENV = HERE / ".venv"
OUT = ROOT / "tests" / "golden" / "synth" / "reference.json"


def ensure_venv():
    """Re-executes this script inside scripts/synth/.venv with the pinned requirements."""
    if Path(sys.prefix).resolve() == VENV.resolve():
        return
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.check_call([sys.executable, "-m", "venv", str(VENV)])
        subprocess.check_call(
            [str(py), "-m", "pip", "install", "--only-binary=:all:", "-r", str(HERE / "requirements.txt")]
        )
    os.execv(str(py), [str(py), str(Path(__file__).resolve())] + sys.argv[1:])


ensure_venv()

import warnings  # noqa: E402

import numpy as np  # noqa: E402
import control as ct  # noqa: E402
import slycot  # noqa: E402
import scipy  # noqa: E402

# python-control's augw still uses its own deprecated connect().
warnings.filterwarnings("ignore", category=FutureWarning)


def tf_factored(gain, num, den):
    """gain * prod(num factors) / prod(den factors), factors highest power first."""
    n = np.array([1.0])
    for f in num:
        n = np.polymul(n, f)
    d = np.array([1.0])
    for f in den:
        d = np.polymul(d, f)
    return ct.tf(gain * n, d)


# The plant and the paper's K come from the shipped config (docs/model.md sections 2 and 4).
with open(ROOT / "config" / "paper-actuator.toml", "rb") as fh:
    CONFIG = tomllib.load(fh)
_DYN = CONFIG["piezo"]["dynamics"]
D_P_UM_PER_V = CONFIG["piezo"]["d_p_um_per_v"]
D_NUM = _DYN["num"]
D_DEN = _DYN["den"]
# D(s) with its right-half-plane zeros reflected to the left half plane: flip the sign of
# the s coefficient of every second-order factor with a negative one.
D_NUM_MP = [[f[0], abs(f[1]), f[2]] if len(f) == 3 else f for f in D_NUM]

PLANT = {"gain": D_P_UM_PER_V * _DYN["gain"], "num": D_NUM, "den": D_DEN}
PLANT_MP = {"gain": D_P_UM_PER_V * _DYN["gain"], "num": D_NUM_MP, "den": D_DEN}
PLANT_D = {"gain": _DYN["gain"], "num": D_NUM, "den": D_DEN}
W1_PAPER = {"gain": 1.0, "num": [[0.03, 1.0]], "den": [[1.0, 0.001]]}
W2_PAPER = {"gain": 1.0, "num": [[2e-5, 1.0]], "den": [[6.25e-5, 5.0]]}
# Other weights: |S| < 10 at high frequency, bandwidth about 1e4 rad/s, |S(0)| < 3e-5;
# |KS| < 20 V/um at low frequency, rolling up to 2000 V/um above 1e5 rad/s.
W1_OTHER = {"gain": 1.0, "num": [[0.1, 1000.0]], "den": [[1.0, 0.03]]}
W2_OTHER = {"gain": 1.0, "num": [[1e-5, 0.05]], "den": [[2e-5, 100.0]]}

# A fourth, harder case for the synthesis itself (not the actuator): an unstable,
# non-minimum-phase, strictly proper plant, so that Y != 0, the coupling condition
# rho(XY) < gamma^2 matters and D22 = 0.
PLANT_UNSTABLE = {"gain": -2.0e3, "num": [[1.0, -2.0e4]], "den": [[1.0, -100.0], [1.0, 3.0e3]]}

PROBLEMS = [
    ("paper", PLANT, W1_PAPER, W2_PAPER),
    ("paper_plant_other_weights", PLANT, W1_OTHER, W2_OTHER),
    ("minimum_phase_plant", PLANT_MP, W1_OTHER, W2_OTHER),
    ("unstable_plant", PLANT_UNSTABLE, W1_OTHER, W2_OTHER),
]

_K = CONFIG["controller"]
K_PAPER = {"gain": _K["gain_v_per_um"], "num": _K["num"], "den": _K["den"]}

W_GRID = np.logspace(-4, 7, 221)
GAMMA_REF_FACTOR = 1.1


def tf_of(d):
    return tf_factored(d["gain"], d["num"], d["den"])


def closed_loop(g, k, w1, w2, w):
    """S, KS, T and the mixed norm on the grid w; K evaluated from its state space (the
    polynomial form loses digits: |S| ~ 1e-6 at low frequency)."""
    gj, kj, w1j, w2j = (np.asarray(s(1j * w)).reshape(-1) for s in (g, k, w1, w2))
    s = 1.0 / (1.0 + gj * kj)
    ks = kj * s
    t = gj * kj * s
    mixed = np.sqrt(np.abs(w1j * s) ** 2 + np.abs(w2j * ks) ** 2)
    return s, ks, t, mixed


def hinf_mixed(g, k, w1, w2):
    """sup_w sqrt(|W1 S|^2 + |W2 K S|^2), dense grid + local refinement."""
    w = np.logspace(-6, 8, 20001)
    _, _, _, m = closed_loop(g, k, w1, w2, w)
    i = int(np.argmax(m))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
    ww = np.logspace(np.log10(lo), np.log10(hi), 2001)
    _, _, _, mm = closed_loop(g, k, w1, w2, ww)
    j = int(np.argmax(mm))
    return float(mm[j]), float(ww[j])


def step_metrics(g, k):
    """Step of the continuous loop (per um): overshoot %, 2 % settling s, static error, peak |U|."""
    t_cl = ct.feedback(ct.series(ct.ss(k), ct.ss(g)), 1)
    u_cl = ct.feedback(ct.ss(k), ct.ss(g))
    slowest = float(np.min(-np.real(ct.poles(t_cl))))
    horizon = min(max(12.0 / slowest, 1e-3), 100.0)
    t = np.linspace(0.0, horizon, 400001)
    y = np.asarray(ct.step_response(t_cl, T=t).outputs).reshape(-1)
    u = np.asarray(ct.step_response(u_cl, T=t).outputs).reshape(-1)
    yf = float(np.real(t_cl(0)))
    out = np.nonzero(np.abs(y - yf) > 0.02 * abs(yf))[0]
    settling = float(t[min(out[-1] + 1, len(t) - 1)]) if len(out) else 0.0
    return {
        "overshoot_pct": float(max(0.0, 100.0 * (y.max() - yf) / abs(yf))),
        "settling_time_s": settling,
        "static_error": 1.0 - yf,
        "peak_u_v_per_um": float(np.abs(u).max()),
        "time_step_s": float(t[1] - t[0]),
    }


LOOP_DELAY_S = 75e-6


def margins(g, k, delay_s):
    """Margins of G K e^(-s delay) on a 1e6-point log grid (no refinement): the smallest
    |gain margin| in dB over the phase crossovers (Im L = 0, Re L < 0), the smallest |phase
    margin| over the gain crossovers, and min |1 + L|."""
    w = np.logspace(-4, 7, 1000001)
    l = (np.asarray(g(1j * w)).reshape(-1) * np.asarray(k(1j * w)).reshape(-1)
         * np.exp(-1j * w * delay_s))
    im = np.imag(l)
    pc = np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (np.real(l[:-1]) < 0))[0]
    gms = [(-20.0 * np.log10(abs(l[i])), w[i]) for i in pc]
    mag = np.abs(l)
    gc = np.nonzero(np.sign(mag[:-1] - 1.0) != np.sign(mag[1:] - 1.0))[0]
    pms = []
    for i in gc:
        pm = 180.0 + np.degrees(np.angle(l[i]))
        pms.append((pm - 360.0 if pm > 180.0 else pm, w[i]))
    gm = min(gms, key=lambda x: abs(x[0])) if gms else (None, None)
    pm = min(pms, key=lambda x: abs(x[0])) if pms else (None, None)
    return {
        "delay_s": delay_s,
        "gain_margin_db": None if gm[0] is None else float(gm[0]),
        "phase_crossover_rad_s": None if gm[1] is None else float(gm[1]),
        "phase_margin_deg": None if pm[0] is None else float(pm[0]),
        "gain_crossover_rad_s": None if pm[1] is None else float(pm[1]),
        "modulus_margin": float(np.min(np.abs(1.0 + l))),
    }


def ss_dict(sys):
    sys = ct.ss(sys)
    return {
        "a": np.asarray(sys.A).tolist(),
        "b": np.asarray(sys.B).tolist(),
        "c": np.asarray(sys.C).tolist(),
        "d": np.asarray(sys.D).tolist(),
    }


def roots_list(r):
    r = sorted(np.asarray(r).reshape(-1), key=lambda z: (abs(z), z.imag))
    return [[float(z.real), float(z.imag)] for z in r]


def controller_info(k_ss):
    k_tf = ct.tf(k_ss)
    return {
        "state_space": ss_dict(k_ss),
        "poles": roots_list(ct.poles(k_ss)),
        "zeros": roots_list(np.roots(np.asarray(k_tf.num[0][0]))),
    }


def solve(name, plant, w1d, w2d):
    g, w1, w2 = tf_of(plant), tf_of(w1d), tf_of(w2d)
    p = ct.augw(ct.ss(g), w1=ct.ss(w1), w2=ct.ss(w2))
    n, m, np_ = p.nstates, p.ninputs, p.noutputs
    A, B, C, D = (np.asarray(x) for x in (p.A, p.B, p.C, p.D))
    out = slycot.sb10ad(n, m, np_, 1, 1, 1e6, A, B, C, D, job=3, gtol=1e-9)
    gamma_opt = float(out[0])
    k_opt = ct.ss(out[1], out[2], out[3], out[4])
    gamma_ref = GAMMA_REF_FACTOR * gamma_opt
    ak, bk, ck, dk, _rcond = slycot.sb10fd(n, m, np_, 1, 1, gamma_ref, A, B, C, D)
    k_ref = ct.ss(ak, bk, ck, dk)
    res = {"name": name, "plant": plant, "w1": w1d, "w2": w2d, "gamma_opt": gamma_opt}
    for tag, k, gam in (("opt", k_opt, gamma_opt), ("ref", k_ref, gamma_ref)):
        s, ks, t, mixed = closed_loop(g, ct.ss(k), w1, w2, W_GRID)
        norm, w_peak = hinf_mixed(g, ct.ss(k), w1, w2)
        cl_poles = ct.poles(ct.feedback(ct.series(ct.ss(k), ct.ss(g)), 1))
        res["controller_" + tag] = dict(
            controller_info(k),
            gamma=gam,
            achieved_norm=norm,
            achieved_norm_w_rad_s=w_peak,
            closed_loop_poles=roots_list(cl_poles),
            closed_loop_stable=bool(np.all(np.real(cl_poles) < 0)),
            step=step_metrics(g, k) if tag == "ref" else None,
            margins=[margins(g, ct.ss(k), d) for d in (0.0, LOOP_DELAY_S)] if tag == "ref" else None,
            freq={
                "s_mag": np.abs(s).tolist(),
                "ks_mag": np.abs(ks).tolist(),
                "t_mag": np.abs(t).tolist(),
                "mixed_mag": mixed.tolist(),
            },
        )
    print(f"{name}: gamma_opt = {gamma_opt:.6f}, ||.|| of K_opt = {res['controller_opt']['achieved_norm']:.6f}, "
          f"gamma_ref = {gamma_ref:.6f}, ||.|| of K_ref = {res['controller_ref']['achieved_norm']:.6f}")
    return res


def paper_k():
    k = tf_of(K_PAPER)
    w1, w2 = tf_of(W1_PAPER), tf_of(W2_PAPER)
    out = {"controller": K_PAPER}
    for tag, plant in (("g_dp_d", PLANT), ("g_d", PLANT_D)):
        g = tf_of(plant)
        norm, w_peak = hinf_mixed(g, k, w1, w2)
        wg = np.logspace(-6, 8, 20001)
        s, ks, _, _ = closed_loop(g, k, w1, w2, wg)
        w1s = np.abs(np.asarray(w1(1j * wg)).reshape(-1) * s)
        w2ks = np.abs(np.asarray(w2(1j * wg)).reshape(-1) * ks)
        cl = ct.poles(ct.feedback(ct.series(ct.ss(k), ct.ss(g)), 1))
        # Optimal gamma of the same weights on this plant.
        p = ct.augw(ct.ss(g), w1=ct.ss(w1), w2=ct.ss(w2))
        o = slycot.sb10ad(p.nstates, p.ninputs, p.noutputs, 1, 1, 1e6,
                          *(np.asarray(x) for x in (p.A, p.B, p.C, p.D)), job=3, gtol=1e-9)
        g0 = float(np.real(g(0)))
        dc_bound = 1.0 / np.sqrt(1.0 / abs(complex(w1(0))) ** 2 + g0 ** 2 / abs(complex(w2(0))) ** 2)
        out[tag] = {
            "plant": plant,
            "mixed_norm": norm,
            "mixed_norm_w_rad_s": w_peak,
            "w1s_norm": float(w1s.max()),
            "w2ks_norm": float(w2ks.max()),
            "closed_loop_stable": bool(np.all(np.real(cl) < 0)),
            "gamma_opt": float(o[0]),
            "dc_lower_bound": float(dc_bound),
        }
        print(f"paper K on {tag}: ||[W1 S; W2 KS]|| = {norm:.6f} at {w_peak:.3g} rad/s "
              f"(||W1 S|| = {w1s.max():.4f}, ||W2 KS|| = {w2ks.max():.4f}); "
              f"gamma_opt = {float(o[0]):.6f}, DC bound = {dc_bound:.6f}")
    return out


def main():
    result = {
        "generated_by": "scripts/synth/reference.py",
        "versions": {
            "control": ct.__version__,
            "slycot": slycot.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
        "method": "python-control augw (v = w - G u, z = [W1 v; W2 u]); gamma_opt from slycot sb10ad "
                  "(job=3, gtol=1e-9); controller_ref = central controller from sb10fd at "
                  f"gamma_ref = {GAMMA_REF_FACTOR} gamma_opt",
        "gamma_ref_factor": GAMMA_REF_FACTOR,
        "w_rad_s": W_GRID.tolist(),
        "problems": [solve(*p) for p in PROBLEMS],
        "paper_controller": paper_k(),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
