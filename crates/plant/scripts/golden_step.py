#!/usr/bin/env python3
"""Golden step response of the linear truth, computed by scipy (not by the plant's code).

The plant's default D_true and H_true, driven by a 12.5 V step that the HV amplifier turns into
a ramp over exactly one 12.5 us sub-step (the default slew, 1e6 V/s), then held. scipy.signal.lsim with
linear interpolation of the input is exact for that piecewise-linear input, so the plant's
y(t) = d_p D_true(s) U and U_o(t) = H_true(s) U must match it to round-off at every tick.

Writes tests/data/step_response.json. Run: python3 crates/plant/scripts/golden_step.py
"""
import json
import os

import numpy as np
from scipy import signal

DP = 0.690e-6
WN = 0.99 * 3687.817782917155
ZETA = 0.0081
POLE = 4100.0
D0 = 5.752e-3 * 3.06e4 * 3.07e8 / (3976.0 * 1.36e7)
A1, A0 = 2 * ZETA * WN, WN * WN
D_GAIN = D0 * POLE * A0 / (3.06e4 * 3.07e8)

d_num = D_GAIN * np.polymul([1.0, 3.06e4], [1.0, -1.95e4, 3.07e8])
d_den = np.polymul([1.0, POLE], [1.0, A1, A0])
h_num = -0.158 * np.polymul(np.polymul([1.0, 5.9e4], [1.0, 236.0]), [1.0, 13.7])
h_den = np.polymul(np.polymul([1.0, 5.5e4], [1.0, 224.0]), [1.0, 12.9])

TS = 50e-6
SUB = 4
H = TS / SUB
TICKS = 400
U = 12.5  # 2048 DAC codes above 0 V (exact); at the default 1e6 V/s it ramps over one sub-step

# The plant starts at rest at t_0; the step is latched at t_0 and ramps over [0, H].
t = np.arange(TICKS * SUB + 1) * H
u = np.minimum(t / H, 1.0) * U

_, y, _ = signal.lsim((DP * d_num, d_den), u, t, interp=True)
_, uo, _ = signal.lsim((h_num, h_den), u, t, interp=True)

out = {
    "about": "12.5 V step, ramp over one 12.5 us sub-step (the default slew); y = d_p D_true U, uo = H_true U "
             "(scipy.signal.lsim, linear input interpolation); one value per 50 us tick",
    "u_v": U,
    "slew_v_per_s": U / H,
    "ts_s": TS,
    "y_m": [float(v) for v in y[::SUB]],
    "uo_v": [float(v) for v in uo[::SUB]],
}
path = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "step_response.json")
with open(path, "w") as f:
    json.dump(out, f, indent=0)
print(f"wrote {path}: {TICKS + 1} ticks, y_max {max(y):.6e} m, uo_end {uo[-1]:.6f} V")
