#!/usr/bin/env python3
"""Independent reference for the force mode's controller (`[force_control]`, docs/gripper.md).

Run by hand (not in CI):

    python3 scripts/force/reference.py          # creates scripts/force/.venv on first run

Reads d_p, s_p, D(s) and `[force_control]` from config/paper-actuator.toml and, with
python-control, for object stiffnesses k log-spaced over the design range:

- the plant U -> F of an object of stiffness k against the tip, in two forms:
  "quasi-static" (the simulated plant's contact: k d_p D(s) / (1 + k s_p)) and "dynamic"
  (the contact force acting back on the cantilever's resonant mode M(s) = w_r^2 / (s^2 + 2
  zeta w_r s + w_r^2), D's lightly damped pole pair: k d_p M(s) / (1 + k s_p M(s)), the
  resonance moving up with k; D's other factors model the electronics, not the mechanics, and
  fed back through the force they make the contact plant unstable, which is not physical);
- the controller C(s) = K_i w_l^2 / (s (s^2 + sqrt(2) w_l s + w_l^2)),
  K_i = 2 pi f_c (1 + k_min s_p) / (k_min d_p);
- the continuous loop's crossover, phase margin and gain margin;
- the discrete closed loop as the engine runs it (C by Tustin, the plant by zero-order hold
  at the loop's rate, one tick of delay): its step response's overshoot and 2 % settling time.

Writes tests/golden/force/reference.json, which crates/engine/tests/force.rs compares with
the engine on the simulated plant.
"""

import json
import math
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
VENV = os.path.join(HERE, ".venv")


def ensure_venv():
    py = os.path.join(VENV, "bin", "python")
    if os.path.realpath(sys.executable) == os.path.realpath(py) or os.environ.get("FORCE_REF_NO_VENV"):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "--quiet", "--only-binary=:all:",
                               "-r", os.path.join(HERE, "requirements.txt")])
    os.execv(py, [py, *sys.argv])


def main():
    ensure_venv()
    import tomllib

    import control as ct
    import numpy as np

    with open(os.path.join(ROOT, "config", "paper-actuator.toml"), "rb") as f:
        cfg = tomllib.load(f)
    ts = 1.0 / cfg["sample_rate_hz"]
    d_p = cfg["piezo"]["d_p_um_per_v"] * 1e-6
    s_p = cfg["piezo"]["s_p_um_per_mn"] * 1e-3
    dyn = cfg["piezo"]["dynamics"]
    num = np.array([1.0])
    for fct in dyn["num"]:
        num = np.polymul(num, fct)
    den = np.array([1.0])
    for fct in dyn["den"]:
        den = np.polymul(den, fct)
    g = dyn["gain"]
    # The resonant mode: the second-order factor of D's denominator with complex roots.
    mode = next(f for f in dyn["den"] if len(f) == 3 and f[1] ** 2 < 4 * f[2])
    fc_cfg = cfg["force_control"]
    k_min, k_max = fc_cfg["stiffness_range_n_per_m"]
    wc = 2 * math.pi * fc_cfg["crossover_hz"]
    wl = 2 * math.pi * fc_cfg["lowpass_hz"]
    ki = wc * (1 + k_min * s_p) / (k_min * d_p)
    c = ct.tf([ki * wl * wl], np.polymul([1.0, 0.0], [1.0, math.sqrt(2) * wl, wl * wl]))
    cz = ct.sample_system(c, ts, method="tustin")
    delay = ct.tf([1.0], [1.0, 0.0], ts)

    rows = []
    for k in np.geomspace(k_min, k_max, 9):
        forms = {
            "quasi-static": ct.tf(g * k * d_p / (1 + k * s_p) * num, den),
            "dynamic": ct.tf([k * d_p * mode[2]], [1.0, mode[1], mode[2] * (1 + k * s_p)]),
        }
        row = {"k_n_per_m": float(k)}
        for name, p in forms.items():
            loop = c * p
            gm, pm, wcg, wcp = ct.margin(loop)
            pz = ct.sample_system(p, ts, method="zoh")
            cl = ct.feedback(delay * cz * pz, 1)
            poles = ct.poles(cl)
            t = np.arange(0, 0.4, ts)
            _, y = ct.step_response(cl, t)
            y = np.asarray(y).ravel()
            final = 1.0
            outside = np.nonzero(np.abs(y - final) > 0.02 * final)[0]
            settle = (float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else float("inf")) if len(outside) else 0.0
            row[name] = {
                "crossover_hz": float(wcp / (2 * math.pi)),
                "phase_margin_deg": float(pm),
                "gain_margin_db": float(20 * math.log10(gm)) if math.isfinite(gm) else None,
                "max_pole_abs": float(np.max(np.abs(poles))),
                "overshoot_pct": float(max(0.0, (np.max(y) - final) * 100)),
                "settle_2pct_ms": settle * 1e3 if math.isfinite(settle) else None,
            }
        rows.append(row)
    # The loader's check (crates/config): the discrete closed loop stable at 16 stiffnesses
    # over the range, with both contact forms.
    worst = 0.0
    for k in np.geomspace(k_min, k_max, 16):
        for p in (ct.tf(g * k * d_p / (1 + k * s_p) * num, den),
                  ct.tf([k * d_p * mode[2]], [1.0, mode[1], mode[2] * (1 + k * s_p)])):
            cl = ct.feedback(delay * cz * ct.sample_system(p, ts, method="zoh"), 1)
            worst = max(worst, float(np.max(np.abs(ct.poles(cl)))))
    if worst >= 1.0:
        sys.exit(f"the force loop is unstable over the stiffness range (largest |pole| {worst})")
    out = {
        "generated_by": "scripts/force/reference.py (python-control %s)" % ct.__version__,
        "ki_v_per_n_s": ki,
        "crossover_hz": fc_cfg["crossover_hz"],
        "lowpass_hz": fc_cfg["lowpass_hz"],
        "stiffness_range_n_per_m": [k_min, k_max],
        "rows": rows,
        "max_pole_abs_16": worst,
    }
    path = os.path.join(ROOT, "tests", "golden", "force", "reference.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    for r in rows:
        q, d = r["quasi-static"], r["dynamic"]
        print(f"k {r['k_n_per_m']:7.0f} N/m  qs: fc {q['crossover_hz']:6.1f} Hz PM {q['phase_margin_deg']:5.1f} "
              f"GM {q['gain_margin_db'] or float('inf'):5.1f} dB os {q['overshoot_pct']:5.2f} % ts {q['settle_2pct_ms'] or float('inf'):6.1f} ms | "
              f"dyn: PM {d['phase_margin_deg']:5.1f} GM {d['gain_margin_db'] or float('inf'):5.1f} dB |p| {d['max_pole_abs']:.6f}")
    print(f"stable at 16 stiffnesses over {k_min:g}-{k_max:g} N/m, both forms: largest |pole| {worst:.6f}")
    print("wrote", os.path.relpath(path, ROOT))


if __name__ == "__main__":
    main()
