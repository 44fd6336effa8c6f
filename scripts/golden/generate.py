#!/usr/bin/env python3
"""Golden vectors for selfsense, from an implementation independent of the Rust code.

Reads scripts/golden/paper-defaults.toml (the single source of every parameter; another
file with --config PATH), and writes tests/golden/*.json (only the observer runs with
--only observer). What each file holds and exactly how it is computed: docs/golden.md.

Two computations run side by side:
- the golden values, in numpy float64 with python-control / scipy (discretisation,
  lfilter, state space), and the observer of docs/observer-spec.md steps 1-11;
- a high-precision cross-check with mpmath (60 digits) from the same float64 continuous
  coefficients: exact Tustin polynomial substitution, ZOH by partial fractions, the
  filters and the observer run in 60-digit arithmetic. The largest deviation of each
  golden array from that cross-check is written beside it (`*_err` keys in the
  `accuracy` objects), so a reader knows how far round-off goes.

Run by hand through run.sh (which installs the pinned versions); not run by CI.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from pathlib import Path

import control as ct
import mpmath as mp
import numpy as np
import scipy
import scipy.signal as sig
import slycot

ROOT = Path(__file__).resolve().parents[2]
# The paper actuator without identified hysteresis and creep (= ObserverParams::paper_defaults);
# --config overrides it.
CONFIG = ROOT / "scripts" / "golden" / "paper-defaults.toml"
OUT = ROOT / "tests" / "golden"

mp.mp.dps = 60

# Lengths of the sequences (kept short: the committed JSON stays under ~7 MB).
N_FILTER = 2000  # impulse / step responses of each discretised filter (0.1 s)
N_DELTA = 4000  # step response of the discrete Delta (0.2 s)
N_LOOP = 6000  # discrete closed loop, 0.3 s
N_OBS = 2000  # observer runs, free and contact (0.1 s)
N_TRI = 20000  # observer run on the triangle sweep (1 s, two periods)
TRI_STRIDE = 20  # observer outputs of the triangle run are stored every 20th sample
N_FREQ = 241  # points of the log frequency grid
CONT_STRIDE = 4  # continuous closed-loop step stored every 4 ticks (200 us)


# ----------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------


def expand(gain: float, factors: list[list[float]]) -> np.ndarray:
    """gain * product of polynomial factors (highest power first), float64, left to right."""
    p = np.array([1.0])
    for f in factors:
        p = np.polymul(p, np.asarray(f, dtype=float))
    return gain * p


def load_config() -> dict:
    with open(CONFIG, "rb") as fh:
        cfg = tomllib.load(fh)
    pz, ca = cfg["piezo"], cfg["charge_amp"]
    par = {
        "fs": float(cfg["sample_rate_hz"]),
        "d_p": pz["d_p_um_per_v"] * 1e-6,  # m/V
        "d_p_um_per_v": pz["d_p_um_per_v"],
        "s_p": pz["s_p_um_per_mn"] * 1e-3,  # m/N
        "alpha": pz["alpha_c_per_m"],  # C/m
        "beta": pz["beta_nc_per_mn"] * 1e-6,  # C/N
        "C": ca["c_feedback_f"],
        "C_r": ca["c_reference_f"],
        "R_fp": ca["r_leak_ohm"],
        "k_DA": ca["k_da_c_per_v"],
        "tau_DA": ca["tau_da_s"],
        "thresholds": [float(x) for x in cfg["hysteresis"]["thresholds_v"]],
        "weights": [float(x) for x in cfg["hysteresis"]["weights_c_per_v"]],
        "force_correction": cfg["observer"]["force_correction"],
    }
    par["Ts"] = 1.0 / par["fs"]
    if "creep" in cfg and cfg["creep"].get("gain", 0.0) != 0.0:
        sys.exit("generate.py: an actuator creep [creep] is configured; not implemented here")

    def tf_section(sec, gain_key="gain"):
        return {
            "gain": float(sec[gain_key]),
            "num_factors": sec["num"],
            "den_factors": sec["den"],
            "num": expand(float(sec[gain_key]), sec["num"]),
            "den": expand(1.0, sec["den"]),
            "method": sec["discretisation"],
            "prewarp_rad_s": float(sec["prewarp_rad_s"]) if "prewarp_rad_s" in sec else None,
        }

    filters = {
        "D": tf_section(pz["dynamics"]),
        "H": tf_section(ca["transfer"]),
        "DA": {
            "gain": par["k_DA"],
            "num_factors": [[1.0]],
            "den_factors": [[par["tau_DA"], 1.0]],
            "num": np.array([par["k_DA"]]),
            "den": np.array([par["tau_DA"], 1.0]),
            "method": "zoh",  # observer-spec.md step 3
            "prewarp_rad_s": None,
        },
        "K": tf_section(cfg["controller"], "gain_v_per_um"),
    }
    return {"par": par, "filters": filters, "raw": cfg}


# ----------------------------------------------------------------------------------------
# float64 discretisation with python-control (the golden coefficients)
# ----------------------------------------------------------------------------------------


def to_zinv(num_z: np.ndarray, den_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polynomials in z (highest power first) -> b, a in powers of z^-1 with a[0] = 1."""
    num_z = np.atleast_1d(np.asarray(num_z, dtype=float))
    den_z = np.atleast_1d(np.asarray(den_z, dtype=float))
    n = len(den_z)
    b = np.concatenate([np.zeros(n - len(num_z)), num_z])
    a0 = den_z[0]
    return b / a0, den_z / a0


def discretise(num, den, method: str, wp: float | None, Ts: float):
    sysc = ct.tf(num, den)
    if method == "zoh":
        sysd = ct.sample_system(sysc, Ts, method="zoh")
    elif method == "tustin":
        sysd = ct.sample_system(sysc, Ts, method="tustin")
    elif method == "tustin-prewarp":
        sysd = ct.sample_system(sysc, Ts, method="tustin", prewarp_frequency=wp)
    else:
        raise ValueError(method)
    return to_zinv(sysd.num[0][0], sysd.den[0][0])


# ----------------------------------------------------------------------------------------
# mpmath cross-check: exact discretisation and filtering in 60 digits
# ----------------------------------------------------------------------------------------


def mp_polymul(p, q):
    r = [mp.mpf(0)] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            r[i + j] += a * b
    return r


def mp_expand(gain, factors):
    p = [mp.mpf(1)]
    for f in factors:
        p = mp_polymul(p, [mp.mpf(x) for x in f])
    return [mp.mpf(gain) * c for c in p]


def mp_tustin(num, den, Ts, wp=None):
    """Exact s = c (1 - z^-1)/(1 + z^-1), c = 2/Ts or wp / tan(wp Ts / 2)."""
    n = len(den) - 1
    num = [mp.mpf(0)] * (len(den) - len(num)) + list(num)
    Ts = mp.mpf(Ts)
    c = 2 / Ts if wp is None else mp.mpf(wp) / mp.tan(mp.mpf(wp) * Ts / 2)
    one_m = [mp.mpf(1), mp.mpf(-1)]
    one_p = [mp.mpf(1), mp.mpf(1)]

    def sub(poly):
        out = [mp.mpf(0)] * (n + 1)
        for i, coef in enumerate(poly):  # coef of s^(n-i)
            k = n - i
            term = [coef * c**k]
            for _ in range(k):
                term = mp_polymul(term, one_m)
            for _ in range(n - k):
                term = mp_polymul(term, one_p)
            for j, t in enumerate(term):
                out[j] += t
        return out

    b, a = sub(num), sub(den)
    return [x / a[0] for x in b], [x / a[0] for x in a]


def mp_roots_of_factors(factors):
    roots = []
    for f in factors:
        f = [mp.mpf(x) for x in f]
        if len(f) == 2:
            roots.append(mp.mpc(-f[1] / f[0]))
        elif len(f) == 3:
            a, b, c = f
            disc = mp.sqrt(mp.mpc(b * b - 4 * a * c))
            roots += [(-b + disc) / (2 * a), (-b - disc) / (2 * a)]
        elif len(f) > 3:
            roots += list(mp.polyroots(f, maxsteps=200, extraprec=200))
    return roots


def mp_polyval(p, x):
    acc = mp.mpc(0)
    for c in p:
        acc = acc * x + c
    return acc


def mp_zoh(num_mp, den_mp, den_factors, Ts):
    """Exact ZOH by partial fractions: G = d + sum c_i/(s - p_i) ->
    Gd = d + sum (c_i/p_i)(e_i - 1)/(z - e_i), e_i = exp(p_i Ts). Distinct, nonzero poles."""
    Ts = mp.mpf(Ts)
    n = len(den_mp) - 1
    num = [mp.mpf(0)] * (len(den_mp) - len(num_mp)) + list(num_mp)
    d = num[0] / den_mp[0]
    rem = [num[i] - d * den_mp[i] for i in range(n + 1)]  # strictly proper remainder
    poles = mp_roots_of_factors(den_factors)
    dden = [den_mp[i] * (n - i) for i in range(n)]
    es = [mp.exp(p * Ts) for p in poles]
    # discrete denominator prod (z - e_i), numerator d*den + sum g_i prod_{j!=i}(z - e_j)
    def prod_except(skip):
        p = [mp.mpc(1)]
        for j, e in enumerate(es):
            if j != skip:
                p = mp_polymul(p, [mp.mpc(1), -e])
        return p

    den_d = prod_except(-1)
    num_d = [d * c for c in den_d]
    for i, p in enumerate(poles):
        ci = mp_polyval(rem, p) / mp_polyval(dden, p)
        gi = ci / p * (es[i] - 1)
        pe = prod_except(i)
        for j, c in enumerate(pe):
            num_d[j + 1] += gi * c
    b = [mp.re(x) for x in num_d]
    a = [mp.re(x) for x in den_d]
    return b, a


def mp_discretise(f, Ts):
    num = mp_expand(f["gain"], f["num_factors"])
    den = mp_expand(1.0, f["den_factors"])
    if f["method_now"] == "zoh":
        return mp_zoh(num, den, f["den_factors"], Ts)
    wp = f["prewarp_rad_s"] if f["method_now"] == "tustin-prewarp" else None
    return mp_tustin(num, den, Ts, wp)


def mp_lfilter(b, a, x):
    """Direct form II transposed in mp arithmetic, a[0] = 1."""
    n = max(len(a), len(b))
    b = list(b) + [mp.mpf(0)] * (n - len(b))
    a = list(a) + [mp.mpf(0)] * (n - len(a))
    z = [mp.mpf(0)] * (n - 1)
    y = []
    for xk in x:
        xk = mp.mpf(xk)
        yk = b[0] * xk + (z[0] if n > 1 else 0)
        for i in range(n - 2):
            z[i] = b[i + 1] * xk - a[i + 1] * yk + z[i + 1]
        if n > 1:
            z[n - 2] = b[n - 1] * xk - a[n - 1] * yk
        y.append(yk)
    return y


def max_rel_err(x, ref) -> float:
    """max |x - ref| / max |ref| over the array (0 if ref is all zero)."""
    x = np.asarray(x, dtype=float)
    ref_f = np.array([float(v) for v in ref])
    scale = float(np.max(np.abs(ref_f))) if len(ref_f) else 0.0
    if scale == 0.0:
        return float(np.max(np.abs(x))) if len(x) else 0.0
    err = max(abs(mp.mpf(float(xi)) - r) for xi, r in zip(x, ref))
    return float(err / scale)


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------


def L(x) -> list:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def cplx(prefix: str, z) -> dict:
    z = np.asarray(z, dtype=complex)
    order = np.lexsort((z.imag, z.real))
    z = z[order]
    return {prefix + "_re": L(z.real), prefix + "_im": L(z.imag)}


def freq_grid(Ts: float) -> np.ndarray:
    # 1 rad/s to just below Nyquist (pi / Ts = 62832 rad/s)
    return np.logspace(0.0, math.log10(6.0e4), N_FREQ)


def fr_cont(num, den, w):
    s = 1j * w
    return np.polyval(num, s) / np.polyval(den, s)


def fr_disc(b, a, w, Ts):
    zinv = np.exp(-1j * w * Ts)
    return np.polyval(b[::-1], zinv) / np.polyval(a[::-1], zinv)


def write_json(name: str, obj) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / name
    with open(path, "w") as fh:
        json.dump(obj, fh, separators=(",", ":"), allow_nan=False)
        fh.write("\n")
    print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size / 1e3:.0f} kB)")


def config_name() -> str:
    """The configuration read, relative to the repository when inside it."""
    try:
        return str(CONFIG.resolve().relative_to(ROOT))
    except ValueError:
        return str(CONFIG)


def versions() -> dict:
    return {
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "control": ct.__version__,
        "slycot": slycot.__version__,
        "mpmath": mp.__version__,
        "config": config_name(),
    }


# ----------------------------------------------------------------------------------------
# 1. D, H, DA, K: continuous and discretised
# ----------------------------------------------------------------------------------------

METHODS = {"zoh": "zoh", "tustin": "tustin", "tustin_prewarp": "tustin-prewarp"}
PREWARP_ALL = 3688.0  # the prewarp frequency used for the tustin_prewarp variant of every filter


def mp_fr(b, a, w, Ts):
    out = []
    for wk in w:
        zinv = mp.exp(mp.mpc(0, -mp.mpf(float(wk)) * mp.mpf(Ts)))
        out.append(mp_polyval(list(b)[::-1], zinv) / mp_polyval(list(a)[::-1], zinv))
    return np.array([complex(v) for v in out])


def mp_roots(a):
    r = mp.polyroots([mp.mpf(x) for x in a], maxsteps=500, extraprec=400)
    return np.array([complex(v) for v in r])


def cascade_impulse(f, method, wp, Ts):
    """python-control: sample the cascade state space, unit-pulse response."""
    sysc = cascade_ss(f["gain"], f["num_factors"], f["den_factors"])
    kw = {"prewarp_frequency": wp} if method == "tustin-prewarp" else {}
    sysd = ct.sample_system(sysc, Ts, method="zoh" if method == "zoh" else "tustin", **kw)
    r = ct.impulse_response(sysd, T=np.arange(N_FILTER) * Ts)
    return np.squeeze(r.outputs) * Ts  # python-control's discrete impulse has area 1


def filters_section(cfgd) -> tuple[dict, dict]:
    par, flt = cfgd["par"], cfgd["filters"]
    Ts = par["Ts"]
    w = freq_grid(Ts)
    out = {"meta": {**versions(), "Ts": Ts, "N": N_FILTER, "prewarp_rad_s": PREWARP_ALL}, "w_rad_s": L(w)}
    accuracy = {}
    disc = {}  # name -> method -> (b, a) as mp lists (exact)
    imp = np.zeros(N_FILTER)
    imp[0] = 1.0
    stp = np.ones(N_FILTER)
    for name, f in flt.items():
        num, den = f["num"], f["den"]
        sysc = ct.tf(num, den)
        hc = fr_cont(num, den, w)
        entry = {
            "units": {"D": "1", "H": "1", "DA": "C/V", "K": "V/um"}[name],
            "configured_method": f["method"],
            "continuous": {
                "gain": f["gain"],
                "num_factors": f["num_factors"],
                "den_factors": f["den_factors"],
                "num": L(num),
                "den": L(den),
                **cplx("poles", sysc.poles()),
                **cplx("zeros", sysc.zeros()),
                "dc_gain": float(np.real(sysc.dcgain())),
                "inf_gain": float(num[0] / den[0]) if len(num) == len(den) else 0.0,
                "fr_re": L(hc.real),
                "fr_im": L(hc.imag),
            },
        }
        disc[name] = {}
        for key, method in METHODS.items():
            # exact discretisation (60 digits), rounded once to float64: the golden b, a
            fm = dict(f, method_now=method, prewarp_rad_s=PREWARP_ALL)
            bm, am = mp_discretise(fm, Ts)
            disc[name][key] = (bm, am)
            b = np.array([float(x) for x in bm])
            a = np.array([float(x) for x in am])
            yim = mp_lfilter(bm, am, [1.0] + [0.0] * (N_FILTER - 1))
            ysm = mp_lfilter(bm, am, [1.0] * N_FILTER)
            dcm = sum(bm) / sum(am)
            h = mp_fr(bm, am, w, Ts)
            # python-control's own discretisation (tf -> ss -> c2d -> tf), float64
            bc, ac = discretise(num, den, method, PREWARP_ALL, Ts)
            entry[key] = {
                "b": L(b),
                "a": L(a),
                **cplx("poles", mp_roots(am)),
                "dc_gain": float(dcm),
                "impulse": [float(v) for v in yim],
                "step": [float(v) for v in ysm],
                "fr_re": L(h.real),
                "fr_im": L(h.imag),
                "b_control": L(bc),
                "a_control": L(ac),
            }
            # float64 direct form II transposed with the rounded golden coefficients
            yi = sig.lfilter(b, a, imp)
            ys = sig.lfilter(b, a, stp)
            hf = fr_disc(b, a, w, Ts)
            bscale = max(abs(v) for v in bm)
            ascale = max(abs(v) for v in am)
            accuracy[f"{name}.{key}"] = {
                "control_b_err": max(float(abs(mp.mpf(x) - y) / bscale) for x, y in zip(bc, bm)),
                "control_a_err": max(float(abs(mp.mpf(x) - y) / ascale) for x, y in zip(ac, am)),
                "control_dc_gain_rel_err": float(abs(mp.mpf(float(np.sum(bc) / np.sum(ac))) - dcm) / abs(dcm)),
                "f64_dc_gain_rel_err": float(abs(mp.mpf(float(np.sum(b) / np.sum(a))) - dcm) / abs(dcm)),
                "f64_lfilter_impulse_err": max_rel_err(yi, yim),
                "f64_lfilter_step_err": max_rel_err(ys, ysm),
                "f64_fr_err": float(np.max(np.abs(hf - h)) / np.max(np.abs(h))),
                "control_vs_exact_step_err": max_rel_err(sig.lfilter(bc, ac, stp), ysm),
                # python-control on a well-conditioned realisation (cascade of sections)
                "control_cascade_ss_impulse_err": max_rel_err(cascade_impulse(f, method, PREWARP_ALL, Ts), yim),
            }
        out[name] = entry
    out["accuracy"] = accuracy
    return out, disc


# ----------------------------------------------------------------------------------------
# 2. Delta, continuous and discrete
# ----------------------------------------------------------------------------------------


def mp_conv(p, q):
    return mp_polymul(list(p), list(q))


def configured_disc(f, Ts):
    """Exact (mp) b, a of a filter discretised as its config section says."""
    return mp_discretise(dict(f, method_now=f["method"]), Ts)


def delta_section(cfgd, w) -> dict:
    par, flt = cfgd["par"], cfgd["filters"]
    Ts = par["Ts"]
    alpha, d_p, C, C_r = par["alpha"], par["d_p"], par["C"], par["C_r"]
    nD, dD = flt["D"]["num"], flt["D"]["den"]
    nH, dH = flt["H"]["num"], flt["H"]["den"]
    # continuous, float64 polynomials
    num = alpha * d_p * np.polymul(nD, dH)
    den = np.polymul(dD, C_r * dH - C * nH)
    sysc = ct.tf(num, den)
    hc = fr_cont(num, den, w)
    # continuous, 60 digits (poles of C_r dH - C nH from mp.polyroots)
    m = lambda v: mp.mpf(float(v))
    nDm, dDm = mp_expand(flt["D"]["gain"], flt["D"]["num_factors"]), mp_expand(1.0, flt["D"]["den_factors"])
    nHm, dHm = mp_expand(flt["H"]["gain"], flt["H"]["num_factors"]), mp_expand(1.0, flt["H"]["den_factors"])
    qm = [m(C_r) * a - m(C) * b for a, b in zip(dHm, nHm)]
    poles_m = mp_roots_of_factors(flt["D"]["den_factors"]) + list(mp.polyroots(qm, maxsteps=500, extraprec=400))
    delta0 = m(alpha) * m(d_p) * nDm[-1] * dHm[-1] / (dDm[-1] * qm[-1])
    deltainf = m(alpha) * m(d_p) * nDm[0] * dHm[0] / (dDm[0] * qm[0])
    # discrete rational Delta_d from the configured Dd and Hd
    bD, aD = configured_disc(flt["D"], Ts)
    bH, aH = configured_disc(flt["H"], Ts)
    G3 = m(C_r) / m(alpha)
    c_a = m(C) / m(alpha)
    bdel = [m(d_p) * x for x in mp_conv(bD, aH)]
    ddel = mp_conv(aD, [G3 * x - c_a * y for x, y in zip(aH, bH)])
    bdel = [x / ddel[0] for x in bdel]
    adel = [x / ddel[0] for x in ddel]
    ystep_m = mp_lfilter(bdel, adel, [1.0] * N_DELTA)
    hd = mp_fr(bdel, adel, w, Ts)
    bdf = np.array([float(x) for x in bdel])
    adf = np.array([float(x) for x in adel])
    # float64 cross-checks: the rational form by lfilter, and the loop form of Fig. 5
    ys_rat = sig.lfilter(bdf, adf, np.ones(N_DELTA))
    ys_loop = delta_loop_f64(np.ones(N_DELTA), par, [float(x) for x in bD], [float(x) for x in aD],
                             [float(x) for x in bH], [float(x) for x in aH])
    return {
        "meta": {**versions(), "Ts": Ts, "N": N_DELTA,
                 "Dd_method": flt["D"]["method"], "Dd_prewarp_rad_s": flt["D"]["prewarp_rad_s"],
                 "Hd_method": flt["H"]["method"]},
        "w_rad_s": L(w),
        "continuous": {
            "num": L(num), "den": L(den),
            **cplx("poles", np.array([complex(p) for p in poles_m])),
            **cplx("zeros", sysc.zeros()),
            "dc_gain": float(delta0), "inf_gain": float(deltainf),
            "fr_re": L(hc.real), "fr_im": L(hc.imag),
        },
        "discrete": {
            "b": L(bdf), "a": L(adf),
            **cplx("poles", mp_roots(adel)),
            "dc_gain": float(sum(bdel) / sum(adel)),
            "step": [float(v) for v in ystep_m],
            "fr_re": L(hd.real), "fr_im": L(hd.imag),
            "Dd_b": [float(x) for x in bD], "Dd_a": [float(x) for x in aD],
            "Hd_b": [float(x) for x in bH], "Hd_a": [float(x) for x in aH],
        },
        "accuracy": {
            "continuous_poles_f64_vs_mp": float(max(min(abs(complex(pm) - p) / abs(complex(pm)) for p in sysc.poles()) for pm in poles_m)),
            "f64_rational_lfilter_step_err": max_rel_err(ys_rat, ystep_m),
            "f64_loop_form_step_err": max_rel_err(ys_loop, ystep_m),
        },
    }


class DF2T:
    """Direct form II transposed, float64, a[0] = 1 (the same recursion as scipy lfilter)."""

    def __init__(self, b, a):
        n = max(len(a), len(b))
        self.b = list(b) + [0.0] * (n - len(b))
        self.a = list(a) + [0.0] * (n - len(a))
        self.z = [0.0] * (n - 1)
        self.n = n

    def feedthrough(self) -> float:
        return self.b[0]

    def past(self) -> float:
        """The part of the next output that depends on past samples only."""
        return self.z[0] if self.n > 1 else 0.0

    def step(self, x: float) -> float:
        b, a, z, n = self.b, self.a, self.z, self.n
        y = b[0] * x + (z[0] if n > 1 else 0.0)
        for i in range(n - 2):
            z[i] = b[i + 1] * x - a[i + 1] * y + z[i + 1]
        if n > 1:
            z[n - 2] = b[n - 1] * x - a[n - 1] * y
        return y


def delta_loop_f64(x, par, bD, aD, bH, aH):
    """Fig. 5 loop, observer-spec.md step 10, float64."""
    alpha, d_p, C, C_r = par["alpha"], par["d_p"], par["C"], par["C_r"]
    G1 = DF2T([d_p * v for v in bD], aD)
    G2 = DF2T([-(C / alpha) * v for v in bH], aH)
    G3 = C_r / alpha
    g2_0 = G2.feedthrough()
    out = np.empty(len(x))
    for k, xk in enumerate(x):
        v = G1.step(float(xk))
        s2 = G2.past()
        yd = (v - s2) / (G3 + g2_0)
        G2.step(yd)
        out[k] = yd
    return out


# ----------------------------------------------------------------------------------------
# 3. The paper's K on G = d_p D: continuous and discrete closed loops
# ----------------------------------------------------------------------------------------


def cascade_ss(gain, num_factors, den_factors):
    """State space of gain * prod(num)/prod(den) as a series of low-order sections
    (better conditioned than one companion form of the expanded polynomials)."""
    nums = sorted(num_factors, key=len, reverse=True)
    dens = sorted(den_factors, key=len, reverse=True)
    sections = []
    used = [False] * len(nums)
    for dfac in dens:
        pick = None
        for i, nfac in enumerate(nums):
            if not used[i] and len(nfac) <= len(dfac):
                pick = i
                break
        if pick is None:
            sections.append(ct.tf([1.0], dfac))
        else:
            used[pick] = True
            sections.append(ct.tf(nums[pick], dfac))
    if not all(used):
        raise ValueError("improper factorisation")
    sys_ = ct.ss([], [], [], [[gain]])
    for s in sections:
        sys_ = ct.series(sys_, ct.ss(s))
    return sys_


def step_metrics(t, y, u, y_final, band=0.02) -> dict:
    y = np.asarray(y)
    peak = float(np.max(y))
    outside = np.nonzero(np.abs(y - y_final) > band * abs(y_final))[0]
    if len(outside) == 0:
        ts = 0.0
    elif outside[-1] == len(y) - 1:
        ts = None  # not settled within the window
    else:
        ts = float(t[outside[-1] + 1])
    i10 = np.nonzero(y >= 0.1 * y_final)[0]
    i90 = np.nonzero(y >= 0.9 * y_final)[0]
    iu = int(np.argmax(np.abs(u)))
    return {
        "y_final": float(y_final),
        "overshoot_percent": float(max(0.0, (peak - y_final) / y_final * 100.0)),
        "peak_y": peak,
        "t_peak_s": float(t[int(np.argmax(y))]),
        "settling_time_2pct_s": ts,
        "rise_time_10_90_s": float(t[i90[0]] - t[i10[0]]) if len(i10) and len(i90) else None,
        "static_error": float(1.0 - y_final),
        "y_at_end": float(y[-1]),
        "error_at_end": float(1.0 - y[-1]),
        "peak_abs_u_v_per_um": float(abs(u[iu])),
        "t_peak_abs_u_s": float(t[iu]),
        "u_final_v_per_um": float(u[-1]),
        "min_y": float(np.min(y)),
    }


def mp_step_cont(num, den):
    """Exact step response of num/den (mp poly, highest first, proper) as
    y(t) = T0 + sum_i r_i/p_i e^{p_i t}; returns (T0, [(p_i, r_i/p_i)]) as complex."""
    n = len(den) - 1
    num = [mp.mpf(0)] * (len(den) - len(num)) + list(num)
    roots = mp.polyroots(den, maxsteps=800, extraprec=800)
    dden = [den[i] * (n - i) for i in range(n)]
    d = num[0] / den[0]
    rem = [num[i] - d * den[i] for i in range(n + 1)]
    T0 = num[-1] / den[-1]
    terms = [(complex(p), complex(mp_polyval(rem, p) / mp_polyval(dden, p) / p)) for p in roots]
    return float(T0), terms, float(d)


def eval_step(T0, terms, t):
    y = np.full(len(t), T0, dtype=complex)
    for p, c in terms:
        y += c * np.exp(p * t)
    return y.real


def closed_loop_section(cfgd) -> dict:
    par, flt = cfgd["par"], cfgd["filters"]
    Ts = par["Ts"]
    dpum = par["d_p_um_per_v"]
    fD, fK = flt["D"], flt["K"]
    Gss = cascade_ss(dpum * fD["gain"], fD["num_factors"], fD["den_factors"])  # um/V
    Kss = cascade_ss(fK["gain"], fK["num_factors"], fK["den_factors"])  # V/um
    Tyr = ct.feedback(ct.series(Kss, Gss), 1)
    Tur = ct.feedback(Kss, Gss)
    # continuous: python-control step response on a fine grid (exact for a step: the
    # state transition over each interval is expm), cross-checked by partial fractions
    T_END = 0.3
    t_fine = np.arange(0, int(round(T_END / (Ts / 10))) + 1) * (Ts / 10)
    ry = ct.step_response(Tyr, T=t_fine)
    ru = ct.step_response(Tur, T=t_fine)
    y_c = np.squeeze(ry.outputs)
    u_c = np.squeeze(ru.outputs)
    # exact: polynomials in 60 digits
    nG = mp_expand(dpum * fD["gain"], fD["num_factors"])
    dG = mp_expand(1.0, fD["den_factors"])
    nK = mp_expand(fK["gain"], fK["num_factors"])
    dK = mp_expand(1.0, fK["den_factors"])
    num_y = mp_conv(nG, nK)
    cl_den = [a + b for a, b in zip(mp_conv(dG, dK), [mp.mpf(0)] * (len(dG) + len(dK) - len(num_y) - 1) + num_y)]
    num_u = mp_conv(nK, dG)
    T0y, termsy, _ = mp_step_cont(num_y, cl_den)
    T0u, termsu, d_u = mp_step_cont(num_u, cl_den)
    y_x = eval_step(T0y, termsy, t_fine)
    u_x = eval_step(T0u, termsu, t_fine)
    # longer horizon for the settling analysis (exact formula is cheap)
    t_long = np.arange(0, 200001) * (Ts / 10)  # 2 s at 5 us
    y_long = eval_step(T0y, termsy, t_long)
    u_long = eval_step(T0u, termsu, t_long)
    cl_poles = [complex(p) for p, _ in termsy]
    cont_metrics = step_metrics(t_fine, y_x, u_x, T0y)
    cont_metrics_2s = step_metrics(t_long, y_long, u_long, T0y)
    # stability margins of the loop
    Lss = ct.series(Kss, Gss)
    gm, pm, wcg, wcp = ct.margin(Lss)

    # discrete loop: Kd tustin-prewarp (config), Gd zoh, one tick of measurement-to-actuation
    bK, aK = configured_disc(fK, Ts)
    fG = dict(fD, gain=dpum * fD["gain"], method_now="zoh")
    bG, aG = mp_discretise(fG, Ts)
    dff = bG[0]
    # left-limit sampling (inputs sampled before the write): y[k] = C x[k] + dff w[k-1]
    # P(z^-1) = Gd(z^-1) - dff + dff z^-1, over the same denominator aG
    bGx, aGx = list(bG) + [mp.mpf(0)], list(aG) + [mp.mpf(0)]
    bP = [bGx[0] - dff] + [bGx[i] - dff * aGx[i] + dff * aGx[i - 1] for i in range(1, len(bGx))]
    yk, wk, ek = mp_loop(bK, aK, bP, aG, N_LOOP)
    t_d = np.arange(N_LOOP) * Ts
    # discrete closed-loop DC gain: y = P z^-1 K e, e = r - y
    Kdc = sum(bK) / sum(aK)
    Pdc = sum(bP) / sum(aG)
    yfin_d = Kdc * Pdc / (1 + Kdc * Pdc)
    disc_metrics = step_metrics(t_d, [float(v) for v in yk], [float(v) for v in wk], float(yfin_d))
    # float64 cross-check with python-control state space
    yk64, wk64 = f64_loop(Gss, Kss, fK["prewarp_rad_s"], Ts, N_LOOP)
    # sample the continuous response on the tick grid for storage
    y_c_ticks = y_x[::10][: N_LOOP + 1]
    u_c_ticks = u_x[::10][: N_LOOP + 1]
    return {
        "meta": {**versions(), "Ts": Ts, "units": "y in um for a 1 um reference step, u in V",
                 "K_method": fK["method"], "K_prewarp_rad_s": fK["prewarp_rad_s"], "G_method": "zoh"},
        "continuous": {
            "t": L(np.arange(0, N_LOOP + 1, CONT_STRIDE) * Ts),
            "y": L(y_c_ticks[::CONT_STRIDE]),
            "u": L(u_c_ticks[::CONT_STRIDE]),
            **cplx("cl_poles", np.array(cl_poles)),
            "cl_dc_gain": T0y,
            "u_dc_gain_v_per_um": T0u,
            "metrics_0_3s": cont_metrics,
            "metrics_2s": cont_metrics_2s,
            "gain_margin": float(gm), "phase_margin_deg": float(pm),
            "w_gain_crossover_rad_s": float(wcp), "w_phase_crossover_rad_s": float(wcg),
        },
        "discrete": {
            "Kd_b": [float(x) for x in bK], "Kd_a": [float(x) for x in aK],
            "Gd_b": [float(x) for x in bG], "Gd_a": [float(x) for x in aG],
            "plant_left_limit_b": [float(x) for x in bP],
            "y": [float(v) for v in yk],
            "w": [float(v) for v in wk],
            "cl_dc_gain": float(yfin_d),
            "metrics": disc_metrics,
        },
        "accuracy": {
            "continuous_control_vs_exact_y": float(np.max(np.abs(y_c - y_x)) / np.max(np.abs(y_x))),
            "continuous_control_vs_exact_u": float(np.max(np.abs(u_c - u_x)) / np.max(np.abs(u_x))),
            "discrete_f64_ss_vs_exact_y": max_rel_err(yk64, yk),
            "discrete_f64_ss_vs_exact_w": max_rel_err(wk64, wk),
        },
    }


def mp_loop(bK, aK, bP, aP, n):
    """r = 1 from k = 0; y[k] = P(w)[k] (bP[0] = 0); e = r - y; w[k+1] = Kd(e)[k]."""
    K = MPDF2T(bK, aK)
    P = MPDF2T(bP, aP)
    ys, ws, es = [], [], []
    w_now = mp.mpf(0)  # w[0], written at t_0 by "tick -1"
    for k in range(n):
        y = P.past()  # bP[0] = 0: y[k] depends on w[k-1] and earlier
        e = 1 - y
        w_next = K.step(e)
        P.step(w_now)  # advance the plant with w[k]
        ys.append(y)
        ws.append(w_now)
        es.append(e)
        w_now = w_next
    return ys, ws, es


class MPDF2T(DF2T):
    def __init__(self, b, a):
        n = max(len(a), len(b))
        self.b = [mp.mpf(v) for v in b] + [mp.mpf(0)] * (n - len(b))
        self.a = [mp.mpf(v) for v in a] + [mp.mpf(0)] * (n - len(a))
        self.z = [mp.mpf(0)] * (n - 1)
        self.n = n


def f64_loop(Gss, Kss, wp, Ts, n):
    Gd = ct.sample_system(Gss, Ts, method="zoh")
    Kd = ct.sample_system(Kss, Ts, method="tustin", prewarp_frequency=wp)
    Ag, Bg, Cg, Dg = (np.asarray(M) for M in (Gd.A, Gd.B, Gd.C, Gd.D))
    Ak, Bk, Ck, Dk = (np.asarray(M) for M in (Kd.A, Kd.B, Kd.C, Kd.D))
    xg = np.zeros((Ag.shape[0], 1))
    xk = np.zeros((Ak.shape[0], 1))
    w_prev = 0.0
    w_now = 0.0
    ys, ws = [], []
    for k in range(n):
        y = float((Cg @ xg)[0, 0] + Dg[0, 0] * w_prev)
        e = 1.0 - y
        w_next = float((Ck @ xk)[0, 0] + Dk[0, 0] * e)
        xk = Ak @ xk + Bk * e
        xg = Ag @ xg + Bg * w_now
        ys.append(y)
        ws.append(w_now)
        w_prev, w_now = w_now, w_next
    return np.array(ys), np.array(ws)


# ----------------------------------------------------------------------------------------
# 4. The complete observer, docs/observer-spec.md steps 1-11 (no reset)
# ----------------------------------------------------------------------------------------

OBS_KEYS = ["q", "L", "QDA", "ys_free", "Gamma", "Qcr", "Fs", "x", "y_hat", "F_hat", "y_hat_qs"]


def observer_coeffs(cfgd) -> dict:
    """Exact (mp) coefficients of the observer's filters, discretised as configured."""
    par, flt = cfgd["par"], cfgd["filters"]
    Ts = par["Ts"]
    bD, aD = configured_disc(flt["D"], Ts)
    bH, aH = configured_disc(flt["H"], Ts)
    bDA, aDA = configured_disc(flt["DA"], Ts)  # ZOH (spec step 3)
    nH = mp_expand(flt["H"]["gain"], flt["H"]["num_factors"])
    dH = mp_expand(1.0, flt["H"]["den_factors"])
    H0 = nH[-1] / dH[-1]
    mp_c = {"bD": bD, "aD": aD, "bH": bH, "aH": aH, "bDA": bDA, "aDA": aDA, "H0": H0}
    f64_c = {k: (float(v) if not isinstance(v, list) else [float(x) for x in v]) for k, v in mp_c.items()}
    return {"mp": mp_c, "f64": f64_c}


class Neumaier:
    def __init__(self):
        self.s = 0.0
        self.c = 0.0

    def add(self, x: float) -> float:
        t = self.s + x
        if abs(self.s) >= abs(x):
            self.c += (self.s - t) + x
        else:
            self.c += (x - t) + self.s
        self.s = t
        return self.s + self.c


H_INPUTS = ("voltage", "quasi-static")  # what H's slow dynamics act on in step 6


def observer_f64(u, uo, c, correction, par, co, h_input="voltage") -> dict:
    """float64: lfilter for the open filters, own loops for the plays, Neumaier leakage
    sum and the Fig. 5 loop form of Delta. h_input: "voltage" (the literal Q_cr of
    docs/model.md section 3, x = U) or "quasi-static" (x = U_eq = Gamma(U) / (alpha d_p),
    no actuator creep)."""
    if h_input not in H_INPUTS:
        raise ValueError(h_input)
    u = np.asarray(u, dtype=float)
    uo = np.asarray(uo, dtype=float)
    n = len(u)
    alpha, beta, C, C_r = par["alpha"], par["beta"], par["C"], par["C_r"]
    d_p, s_p, Ts, R_fp = par["d_p"], par["s_p"], par["Ts"], par["R_fp"]
    q = C_r * u - C * uo  # step 1 (q_off = 0)
    acc = Neumaier()
    S = np.array([acc.add(float(v)) for v in u])
    Lk = (Ts / R_fp) * S  # step 2
    QDA = sig.lfilter(co["bDA"], co["aDA"], u)  # step 3
    ys_free = (q - QDA - Lk) / alpha  # step 4
    r, wts = par["thresholds"], par["weights"]  # step 5
    p = [0.0] * len(r)
    G = np.empty(n)
    for k in range(n):
        uk = float(u[k])
        g = 0.0
        for i in range(len(r)):
            p[i] = max(uk - r[i], min(uk + r[i], p[i]))
            g += wts[i] * p[i]
        G[k] = g
    xh = u if h_input == "voltage" else G / (alpha * d_p)  # step 6: H's input
    Hx = sig.lfilter(co["bH"], co["aH"], xh)
    Qcr = QDA - C * (Hx - co["H0"] * xh)  # step 6 (no actuator creep)
    Fs = (q - Qcr - G - Lk) / beta  # step 7
    cw = np.full(n, float(c))  # step 8, forced
    if correction == "corrected":  # step 9
        x = ys_free - cw * (beta / alpha) * Fs
    else:
        x = ys_free.copy()
    yd = delta_loop_f64(x, par, co["bD"], co["aD"], co["bH"], co["aH"])  # step 10
    y_hat = yd - cw * s_p * Fs  # step 11
    return {"q": q, "L": Lk, "QDA": QDA, "ys_free": ys_free, "Gamma": G, "Qcr": Qcr, "Fs": Fs,
            "x": x, "y_hat": y_hat, "F_hat": Fs.copy(), "y_hat_qs": ys_free.copy(), "yd": yd}


def observer_mp(u, uo, c, correction, par, co, h_input="voltage") -> dict:
    """The same steps in 60-digit arithmetic with the exact coefficients."""
    if h_input not in H_INPUTS:
        raise ValueError(h_input)
    m = lambda v: mp.mpf(float(v))
    alpha, beta, C, C_r = m(par["alpha"]), m(par["beta"]), m(par["C"]), m(par["C_r"])
    d_p, s_p, Ts, R_fp = m(par["d_p"]), m(par["s_p"]), m(par["Ts"]), m(par["R_fp"])
    r = [m(v) for v in par["thresholds"]]
    wts = [m(v) for v in par["weights"]]
    DA = MPDF2T(co["bDA"], co["aDA"])
    Hf = MPDF2T(co["bH"], co["aH"])
    G1 = MPDF2T([d_p * v for v in co["bD"]], co["aD"])
    G2 = MPDF2T([-(C / alpha) * v for v in co["bH"]], co["aH"])
    G3 = C_r / alpha
    g2_0 = G2.feedthrough()
    cw = m(c)
    S = mp.mpf(0)
    p = [mp.mpf(0)] * len(r)
    out = {k: [] for k in OBS_KEYS + ["yd"]}
    for uk_f, uok_f in zip(u, uo):
        uk, uok = m(uk_f), m(uok_f)
        q = C_r * uk - C * uok
        S += uk
        Lk = Ts / R_fp * S
        QDA = DA.step(uk)
        ys = (q - QDA - Lk) / alpha
        g = mp.mpf(0)
        for i in range(len(r)):
            p[i] = max(uk - r[i], min(uk + r[i], p[i]))
            g += wts[i] * p[i]
        xh = uk if h_input == "voltage" else g / (alpha * d_p)
        Qcr = QDA - C * (Hf.step(xh) - co["H0"] * xh)
        Fs = (q - Qcr - g - Lk) / beta
        x = ys - cw * (beta / alpha) * Fs if correction == "corrected" else ys
        v = G1.step(x)
        yd = (v - G2.past()) / (G3 + g2_0)
        G2.step(yd)
        y_hat = yd - cw * s_p * Fs
        for k, val in zip(OBS_KEYS + ["yd"], [q, Lk, QDA, ys, g, Qcr, Fs, x, y_hat, Fs, ys, yd]):
            out[k].append(val)
    return out


def scenario_inputs(cfgd, co64) -> dict:
    par = cfgd["par"]
    Ts, beta, C = par["Ts"], par["beta"], par["C"]
    # (a) free: 20 V step at k = K0, uo = Hd(u)
    K0 = 20
    u_step = np.where(np.arange(N_OBS) >= K0, 20.0, 0.0)
    uo_free = sig.lfilter(co64["bH"], co64["aH"], u_step)
    # (b) contact: the same plus a force, raised-cosine ramp 0 -> 1 mN over [30 ms, 70 ms)
    F_MAX, T1, T2 = 1.0e-3, 0.030, 0.070
    t = np.arange(N_OBS) * Ts
    ramp = np.clip((t - T1) / (T2 - T1), 0.0, 1.0)
    F = F_MAX * 0.5 * (1.0 - np.cos(np.pi * ramp))
    uo_contact = uo_free - beta * F / C
    # (c) triangle: +-100 V, 2 Hz (10000 samples a period), from 0 going up, two periods
    ph = np.arange(N_TRI) % 10000
    mtri = np.where(ph <= 2500, ph, np.where(ph <= 7500, 5000 - ph, ph - 10000))
    u_tri = mtri.astype(float) / 25.0
    uo_tri = sig.lfilter(co64["bH"], co64["aH"], u_tri)
    # (d) contact on an actuator that matches the observer's own free model exactly:
    # q = Gamma(u) + Qcr(u) + L(u) + beta F, so F_s = F to round-off
    mod = observer_f64(u_step, uo_free, 0.0, "corrected", par, co64)
    uo_model = (par["C_r"] * u_step - (mod["Gamma"] + mod["Qcr"] + mod["L"])) / C - beta * F / C
    return {
        "contact_model": {"u": u_step, "uo": uo_model, "F_true": F,
                          "description": ("u and F as in contact; uo = (C_r u - (Gamma + Qcr + L)) / C - beta F / C with "
                                          "Gamma, Qcr, L computed in float64 by this script's observer (steps 2, 3, 5, 6): "
                                          "the observer's free-charge model holds exactly, so Fs = F to round-off")},
        "free": {"u": u_step, "uo": uo_free, "F_true": np.zeros(N_OBS),
                 "description": f"u = 20 V for k >= {K0} (0 before), uo = Hd(u) (lfilter, Hd as configured), F = 0"},
        "contact": {"u": u_step, "uo": uo_contact, "F_true": F,
                    "description": (f"u as in free; F = {F_MAX} N * (1 - cos(pi * clip((t - {T1}) / ({T2} - {T1}), 0, 1))) / 2, "
                                    "t = k Ts; uo = Hd(u) - beta F / C")},
        "triangle": {"u": u_tri, "uo": uo_tri, "F_true": np.zeros(N_TRI),
                     "description": ("u[k] = m[k] / 25.0 with m the integer triangle of period 10000 samples: p = k mod 10000; "
                                     "m = p (p <= 2500), 5000 - p (p <= 7500), p - 10000 (else); uo = Hd(u); F = 0")},
    }


RUNS = [
    # file name, scenario, c, force_correction, stride, h_input (step 6)
    ("observer_free.json", "free", 0.0, "corrected", 1, "voltage"),
    ("observer_contact_c0.json", "contact", 0.0, "corrected", 1, "voltage"),
    ("observer_contact_c1_corrected.json", "contact", 1.0, "corrected", 1, "voltage"),
    ("observer_contact_c1_paper.json", "contact", 1.0, "paper", 1, "voltage"),
    ("observer_contact_model_c1_corrected.json", "contact_model", 1.0, "corrected", 1, "voltage"),
    ("observer_triangle.json", "triangle", 0.0, "corrected", TRI_STRIDE, "voltage"),
    # the same inputs with H's slow dynamics on U_eq = Gamma(U) / (alpha d_p)
    ("observer_free_qs.json", "free", 0.0, "corrected", 1, "quasi-static"),
    ("observer_triangle_qs.json", "triangle", 0.0, "corrected", TRI_STRIDE, "quasi-static"),
]


def observer_runs(cfgd) -> tuple[list, dict]:
    par = cfgd["par"]
    co = observer_coeffs(cfgd)
    sc = scenario_inputs(cfgd, co["f64"])
    files = []
    notes = {}
    for fname, scen, c, corr, stride, h_input in RUNS:
        s = sc[scen]
        r64 = observer_f64(s["u"], s["uo"], c, corr, par, co["f64"], h_input)
        rmp = observer_mp(s["u"], s["uo"], c, corr, par, co["mp"], h_input)
        if c == 0.0:
            other = observer_f64(s["u"], s["uo"], c, "paper" if corr == "corrected" else "corrected", par, co["f64"],
                                 h_input)
            same = all(np.array_equal(other[k], r64[k]) for k in OBS_KEYS)
            if not same:
                raise AssertionError("c = 0: corrected and paper differ")
        # rational form of Delta in float64 on the same x, for the record
        bdel, adel = delta_rational_f64(par, co["f64"])
        yd_rat = sig.lfilter(bdel, adel, r64["x"])
        acc = {f"f64_{k}_err": max_rel_err(r64[k], rmp[k]) for k in OBS_KEYS + ["yd"]}
        acc["f64_rational_vs_exact_yd_err"] = max_rel_err(yd_rat, rmp["yd"])
        idx = np.arange(0, len(s["u"]), stride)
        obj = {
            "meta": {**versions(), "Ts": par["Ts"], "scenario": scen, "description": s["description"],
                     "c": c, "force_correction": corr, "mode": "contact" if c == 1.0 else "free",
                     "n_input": len(s["u"]), "stride": stride, "n_output": len(idx),
                     "dynamics": "loop", "Dd_method": cfgd["filters"]["D"]["method"],
                     "Dd_prewarp_rad_s": cfgd["filters"]["D"]["prewarp_rad_s"],
                     "Hd_method": cfgd["filters"]["H"]["method"], "DA_method": "zoh",
                     "coefficients": {k: (v if isinstance(v, list) else v) for k, v in co["f64"].items()}},
            "u": L(s["u"]),
            "uo": L(s["uo"]),
            "F_true": L(s["F_true"]),
            "k": [int(i) for i in idx],
            **{k: [float(rmp[k][i]) for i in idx] for k in OBS_KEYS},
            "accuracy": acc,
        }
        if h_input != "voltage":
            # absent in the older files: there H's slow dynamics act on U ("voltage")
            obj["meta"]["charge_amp_dynamics_on"] = h_input
            obj["meta"]["description"] += ("; step 6 filters U_eq = Gamma(U) / (alpha d_p) instead of U: "
                                           "Qcr = QDA - C (Hd(U_eq) - H(0) U_eq)")
        # natural scales for comparisons: charges by max|q|, forces by max|q|/beta,
        # displacements by max|q|/alpha (Fs and y_hat are differences of charges)
        qs = float(max(abs(v) for v in rmp["q"]))
        obj["meta"]["scale"] = {
            "q": qs, "L": qs, "QDA": qs, "Gamma": qs, "Qcr": qs,
            "Fs": qs / par["beta"], "F_hat": qs / par["beta"],
            "ys_free": qs / par["alpha"], "y_hat_qs": qs / par["alpha"], "x": qs / par["alpha"],
            "y_hat": qs / par["alpha"] + (qs / par["beta"]) * par["s_p"] * c,
        }
        acc["max_err_over_scale"] = {k: max_rel_err(r64[k], rmp[k]) * float(max(abs(v) for v in rmp[k])) / obj["meta"]["scale"][k]
                                     for k in OBS_KEYS}
        files.append((fname, obj))
        notes[fname] = {"final": {k: float(rmp[k][-1]) for k in OBS_KEYS}, "accuracy": acc,
                        "F_true_final": float(s["F_true"][-1]),
                        "max_abs": {k: float(max(abs(v) for v in rmp[k])) for k in OBS_KEYS}}
    return files, notes


def delta_rational_f64(par, co):
    alpha, d_p, C, C_r = par["alpha"], par["d_p"], par["C"], par["C_r"]
    b = d_p * np.polymul(co["bD"], co["aH"])
    a = np.polymul(co["aD"], (C_r / alpha) * np.asarray(co["aH"]) - (C / alpha) * np.asarray(co["bH"]))
    return b / a[0], a / a[0]


# ----------------------------------------------------------------------------------------
# H-infinity check of the paper's K (docs/model.md section 4) and the summary
# ----------------------------------------------------------------------------------------


def hinf_section(cfgd) -> dict:
    par, flt = cfgd["par"], cfgd["filters"]
    fD, fK = flt["D"], flt["K"]
    G = cascade_ss(par["d_p_um_per_v"] * fD["gain"], fD["num_factors"], fD["den_factors"])
    K = cascade_ss(fK["gain"], fK["num_factors"], fK["den_factors"])
    W1 = ct.ss(ct.tf([0.03, 1.0], [1.0, 0.001]))
    W2 = ct.ss(ct.tf([2e-5, 1.0], [6.25e-5, 5.0]))
    S = ct.feedback(ct.ss([], [], [], [[1.0]]), ct.series(K, G))
    KS = ct.series(S, K)
    P1, P2 = ct.series(S, W1), ct.series(KS, W2)
    n1, n2 = P1.A.shape[0], P2.A.shape[0]
    A = np.block([[P1.A, np.zeros((n1, n2))], [np.zeros((n2, n1)), P2.A]])
    B = np.vstack([P1.B, P2.B])
    Cm = np.block([[P1.C, np.zeros((1, n2))], [np.zeros((1, n1)), P2.C]])
    Dm = np.vstack([P1.D, P2.D])
    stack = ct.ss(A, B, Cm, Dm)
    _, _, info = ct.mixsyn(G, w1=W1, w2=W2)
    G0 = float(np.real(G.dcgain()))
    return {
        "paper_K_norm_W1S": float(ct.norm(P1, p="inf")),
        "paper_K_norm_W2KS": float(ct.norm(P2, p="inf")),
        "paper_K_norm_stack": float(ct.norm(stack, p="inf")),
        "mixsyn_gamma_optimal": float(info[0]),
        "lower_bound_W2_0_over_G_0": float(0.2 / G0),
        "paper_printed_gamma": 0.2,
        "note": ("with integral-like action S(0) ~ 0 so K S(0) ~ 1/G(0) and ||W2 K S|| >= W2(0)/G(0) = 0.2/0.6895 = 0.29006; "
                 "gamma = 0.2 cannot be reached with G = d_p D in um/V"),
    }


def main() -> None:
    import warnings

    global CONFIG
    ap = argparse.ArgumentParser(description="Writes tests/golden/*.json (docs/golden.md).")
    ap.add_argument("--config", type=Path, default=CONFIG,
                    help="actuator configuration (default: scripts/golden/paper-defaults.toml)")
    ap.add_argument("--only", choices=["all", "observer"], default="all",
                    help="'observer': write only the observer_*.json runs (summary.json is not updated)")
    args = ap.parse_args()
    CONFIG = args.config.resolve()
    warnings.simplefilter("ignore")  # scipy's LinAlgWarning on python-control's K discretisation
    cfgd = load_config()
    par = cfgd["par"]
    if args.only == "observer":
        files, _ = observer_runs(cfgd)
        for fname, obj in files:
            write_json(fname, obj)
        return
    filt, _ = filters_section(cfgd)
    write_json("filters.json", filt)
    delta = delta_section(cfgd, freq_grid(par["Ts"]))
    write_json("delta.json", delta)
    cl = closed_loop_section(cfgd)
    write_json("closed_loop.json", cl)
    files, notes = observer_runs(cfgd)
    for fname, obj in files:
        write_json(fname, obj)
    hinf = hinf_section(cfgd)
    cm, dm = cl["continuous"]["metrics_2s"], cl["discrete"]["metrics"]
    spec = lambda mt: {
        "no_overshoot": mt["overshoot_percent"] == 0.0,
        "overshoot_below_0_01_percent": mt["overshoot_percent"] < 0.01,
        "settling_below_100ms": mt["settling_time_2pct_s"] is not None and mt["settling_time_2pct_s"] < 0.1,
        "static_error_below_1e-4": abs(mt["static_error"]) < 1e-4,
        "peak_u_at_most_5_v_per_um": mt["peak_abs_u_v_per_um"] <= 5.0,
    }
    summary = {
        "meta": versions(),
        "D": {"dc_gain": filt["D"]["continuous"]["dc_gain"], "inf_gain": filt["D"]["continuous"]["inf_gain"]},
        "H": {"dc_gain": filt["H"]["continuous"]["dc_gain"], "inf_gain": filt["H"]["continuous"]["inf_gain"]},
        "K": {"dc_gain": filt["K"]["continuous"]["dc_gain"],
              "tustin_prewarp_dc_gain": filt["K"]["tustin_prewarp"]["dc_gain"],
              "tustin_dc_gain": filt["K"]["tustin"]["dc_gain"], "zoh_dc_gain": filt["K"]["zoh"]["dc_gain"]},
        "DA": {"dc_gain": filt["DA"]["continuous"]["dc_gain"]},
        "alpha_from_C_r_C_H0_d_p": (par["C_r"] - par["C"] * filt["H"]["continuous"]["dc_gain"]) / par["d_p"],
        "alpha_config": par["alpha"],
        "delta": {
            "poles_re": delta["continuous"]["poles_re"], "poles_im": delta["continuous"]["poles_im"],
            "dc_gain": delta["continuous"]["dc_gain"], "inf_gain": delta["continuous"]["inf_gain"],
            "discrete_dc_gain": delta["discrete"]["dc_gain"],
            "discrete_poles_re": delta["discrete"]["poles_re"], "discrete_poles_im": delta["discrete"]["poles_im"],
        },
        "closed_loop_continuous": {**cm, "cl_poles_re": cl["continuous"]["cl_poles_re"],
                                   "cl_poles_im": cl["continuous"]["cl_poles_im"],
                                   "gain_margin": cl["continuous"]["gain_margin"],
                                   "phase_margin_deg": cl["continuous"]["phase_margin_deg"],
                                   "w_gain_crossover_rad_s": cl["continuous"]["w_gain_crossover_rad_s"],
                                   "specs": spec(cm)},
        "closed_loop_discrete": {**dm, "specs": spec(dm)},
        "hinf": hinf,
        "observer_final": {f: n["final"] for f, n in notes.items()},
        "accuracy": {
            "filters": filt["accuracy"], "delta": delta["accuracy"], "closed_loop": cl["accuracy"],
            "observer": {f: n["accuracy"] for f, n in notes.items()},
        },
    }
    write_json("summary.json", summary)
    total = sum(p.stat().st_size for p in OUT.glob("*.json"))
    print(f"total {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
