#!/usr/bin/env python3
"""A step series in displacement control through selfsensed, recorded, loaded and plotted.

    python3 python/examples/step_series.py --spawn --out out/step-series
    python3 python/examples/step_series.py --socket /run/selfsense/selfsensed.sock

``--spawn`` starts a daemon of its own on the simulated plant (``$SELFSENSED`` or
``--selfsensed``, the repository's ``config/paper-actuator.toml``); otherwise the running
daemon at ``--socket`` (default ``$SELFSENSE_SOCKET``) is used, and is left in observe mode.
Writes ``OUT/step-series.csv`` (with its sidecar) and ``OUT/step-series.png``: y_ref, y_hat
and, on the simulated plant, the true tip y, over U.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import selfsense  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def run(client: selfsense.Client, steps: list[str], dwell_s: float, out: Path) -> Path:
    """Runs the series in control while recording (in the daemon's recording directory,
    under a time-stamped name: the daemon never overwrites a recording), copies the
    recording and its sidecar to ``out``; returns the copy's CSV."""
    rate = client.status().sample_rate_hz
    client.mode("control")
    with client.recording() as info:
        client.wait_ticks(int(0.05 * rate))  # a little of the start
        for target in steps:
            client.ref(selfsense.Step(target))
            client.wait_ticks(int(dwell_s * rate))  # loop time: a loaded machine waits longer
    client.mode("observe")
    src = Path(info.path)
    csv = out / "step-series.csv"
    shutil.copyfile(src, csv)
    shutil.copyfile(src.with_name(src.stem + ".meta.json"), out / "step-series.meta.json")
    return csv


def plot(rec: selfsense.Recording, png: Path) -> None:
    """y_ref, y_hat (and the truth if recorded) in um over U in V, against time."""
    df = rec.channel(0)
    t = df["t_s"] - df["t_s"].iloc[0]
    fig, (ax_y, ax_u) = plt.subplots(2, 1, sharex=True, figsize=(10, 6), height_ratios=[3, 1])
    ax_y.plot(t, df["y_ref_m"] * 1e6, label="y_ref", color="black", linestyle="--")
    if df["y_true_m"].notna().any():
        ax_y.plot(
            t, df["y_true_m"] * 1e6, label="y (simulated truth)", color="tab:green", lw=4, alpha=0.4
        )
    ax_y.plot(t, df["y_hat_m"] * 1e6, label="y_hat", color="tab:blue", lw=1)
    ax_y.set_ylabel("displacement (um)")
    ax_y.legend(loc="upper left")
    ax_y.grid(alpha=0.3)
    ax_y.set_title(f"step series in control: {len(df)} ticks, {rec.dropped_frames} dropped")
    ax_u.plot(t, df["u_v"], color="tab:red")
    ax_u.set_ylabel("U (V)")
    ax_u.set_xlabel("time (s)")
    ax_u.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def main() -> None:
    """Parses the arguments, runs, loads, plots and prints the final error of each step."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--socket", help="the daemon's socket (default $SELFSENSE_SOCKET)")
    ap.add_argument("--spawn", action="store_true", help="start a simulated daemon of our own")
    ap.add_argument("--selfsensed", help="the daemon binary for --spawn (default $SELFSENSED)")
    ap.add_argument("--steps", default="2um,5um,10um,5um,0um", help="the step levels")
    ap.add_argument("--dwell", type=float, default=0.15, help="loop seconds per step")
    ap.add_argument("--out", type=Path, default=Path("out/step-series"), help="output directory")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    steps = args.steps.split(",")

    with contextlib.ExitStack() as stack:
        socket = args.socket
        if args.spawn:
            model = REPO / "config" / "paper-actuator.toml"
            daemon = stack.enter_context(selfsense.SimDaemon(model, binary=args.selfsensed))
            socket = daemon.socket
        client = stack.enter_context(selfsense.Client(socket))
        csv = run(client, steps, args.dwell, args.out)

    rec = selfsense.load_recording(csv)
    png = args.out / "step-series.png"
    plot(rec, png)
    df = rec.channel(0)
    print(f"recording {csv}: {len(df)} rows, {rec.dropped_frames} dropped")
    control = df[df["mode"] == "control"]
    segment = (control["y_ref_m"] != control["y_ref_m"].shift()).cumsum()
    for _, rows in control.groupby(segment):
        y_ref, last = rows["y_ref_m"].iloc[0], rows.iloc[-1]
        print(
            f"  y_ref {y_ref * 1e6:6.2f} um for {len(rows):5d} ticks: at its end y_hat - y_ref "
            f"{(last['y_hat_m'] - y_ref) * 1e9:+7.1f} nm, y - y_ref "
            f"{(last['y_true_m'] - y_ref) * 1e9:+7.1f} nm"
        )
    print(f"plot {png}")


if __name__ == "__main__":
    main()
