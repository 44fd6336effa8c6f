#!/usr/bin/env python3
"""Independent replay input: a linear piezo actuator simulated from its physics, written as a
generic CSV (the format a lab's DAQ would export), with its true displacement and force.

This does not run the observer. It simulates the actuator of
tests/data/replay-linear-actuator.toml exactly (continuous time, the voltage held between
samples, closed-form responses of first-order systems), in pure Python:

    y_free = d_p D(s) U,  D(s) = 1 / (tau_m s + 1)          free displacement
    y      = y_free - s_p F                                  tip under the known force F(t)
    C_r U - C U_o = (C_r - C H(s)) U + beta F + L + Q_DA     charge seen by the amplifier
    L      = (1 / R_fp) int U dt,  Q_DA = k_DA / (1 + tau_DA s) U
    H(s)   = h_inf (s + z) / (s + p)

so U_o = H(s) U - (beta F + L + Q_DA) / C. The charge-amplifier reset relay closes for a few
samples (U_o = 0); after it opens U_o integrates from 0 again (an offset in the charge).

At steady state (constant U and F) the complete observer with the config above must give
y_hat = d_p U - s_p F and F_hat = F (corrected form, in contact), the paper's literal form
y_hat + (beta / alpha) F, and the quasi-static observer (Eq. 4) d_p U + (beta / alpha) F.

Usage: python3 scripts/replay/make_input.py [OUT.csv]   (default tests/data/replay-linear.csv)
Columns: t_s, u_v, uo_v, reset, y_ext_um, f_ext_mn (units in the suffixes; the last two in
engineering units on purpose, so the replay's unit conversion is exercised).
"""

import math
import sys

# The actuator (must match tests/data/replay-linear-actuator.toml).
RATE_HZ = 1000.0
TS = 1.0 / RATE_HZ
D_P = 0.5e-6  # m/V
S_P = 1.5e-3  # m/N
TAU_M = 0.01  # s, D(s) = 1 / (tau_m s + 1)
C = 47e-9  # F
C_R = 8.2e-9  # F
R_FP = 1.0e10  # ohm
K_DA = -2.0e-10  # C/V
TAU_DA = 0.02  # s
H_INF, H_Z, H_P = -0.25, 200.0, 250.0  # H(s) = h_inf (s + z) / (s + p)
BETA = 1.0e-6  # C/N

DURATION_S = 4.0
RESET_AT_S, RESET_TICKS = 2.0, 5


def voltage_written_at(t):
    """The voltage command written at time t (held until the next sample)."""
    if t < 0.1 - 1e-12:
        return 0.0
    if t < 2.5 - 1e-12:
        return 40.0
    return 60.0


def force_at(t):
    """The known tip force, N: 0, a ramp to 2 mN over [1.0, 1.2] s, held, a ramp back to 0
    over [3.0, 3.2] s."""
    f = 2e-3
    if t <= 1.0:
        return 0.0
    if t < 1.2:
        return f * (t - 1.0) / 0.2
    if t <= 3.0:
        return f
    if t < 3.2:
        return f * (3.2 - t) / 0.2
    return 0.0


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/data/replay-linear.csv"
    n = int(round(DURATION_S * RATE_HZ)) + 1
    pm = math.exp(-TS / TAU_M)
    ph = math.exp(-H_P * TS)
    pda = math.exp(-TS / TAU_DA)
    y_free = 0.0  # d_p D(s) U
    xh = 0.0  # state of 1 / (s + p) driven by U
    q_da = 0.0
    leak_int = 0.0  # integral of U dt
    uo_offset = 0.0
    reset_k0 = int(round(RESET_AT_S * RATE_HZ))
    rows = []
    for k in range(n):
        t = k * TS
        # The voltage held over (t_{k-1}, t_k]: written at the previous sample (0 before).
        u = voltage_written_at((k - 1) * TS) if k > 0 else 0.0
        if k > 0:
            # Exact responses over one period with U constant at u.
            y_free = pm * y_free + (1.0 - pm) * D_P * u
            xh = ph * xh + (1.0 - ph) / H_P * u
            q_da = pda * q_da + (1.0 - pda) * K_DA * u
            leak_int += u * TS
        f = force_at(t)
        # H(s) = h_inf (1 + (z - p) / (s + p)).
        hu = H_INF * (u + (H_Z - H_P) * xh)
        uo_model = hu - (BETA * f + leak_int / R_FP + q_da) / C
        resetting = reset_k0 <= k < reset_k0 + RESET_TICKS
        if resetting:
            uo = 0.0
            uo_offset = uo_model
        else:
            uo = uo_model - uo_offset
        y = y_free - S_P * f
        rows.append((t, u, uo, 1 if resetting else 0, y * 1e6, f * 1e3))
    with open(out, "w", encoding="ascii", newline="\n") as fh:
        fh.write("t_s,u_v,uo_v,reset,y_ext_um,f_ext_mn\n")
        for t, u, uo, r, y_um, f_mn in rows:
            fh.write(f"{t:.6f},{u:.12g},{uo:.12g},{r},{y_um:.12g},{f_mn:.12g}\n")
    print(f"wrote {out}: {n} rows at {RATE_HZ:g} Hz")


if __name__ == "__main__":
    main()
