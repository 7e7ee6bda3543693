"""Generate tasks/data/operator_stream.csv: a recorded-operator-like twist stream.

Run once (``python tasks/data/make_operator_stream.py``); the CSV is committed, so the
task does not depend on this script or its random generator.

The stream imitates an operator nudging the end effector with a 6-axis spacemouse:
gestures of 0.8-2.5 s on mostly one axis at a time (about 10 % cross-talk onto the
others, as a spacemouse's cap couples), each a smooth sin² bump in speed, separated
by pauses of 0.3-1.5 s with nothing commanded (the device's dead band). Peak speeds
are at most 15 mm/s and 3 °/s. The sign of each gesture steers the integrated offset
back towards the start whenever it has drifted past half of its budget (±25 mm per
axis, ±4° per axis), so the pose stays where the opening allows.

Columns: t [s], vx, vy, vz [m/s], wx, wy, wz [rad/s] — world-aligned twist of the end
effector, sampled at 50 Hz, t from 0 to 30 s.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

RATE = 50.0  # [Hz] a spacemouse reports at 50-100 Hz
DURATION = 30.0  # [s]
V_MAX = 0.015  # [m/s]
W_MAX = math.radians(3.0)  # [rad/s]
BUDGET = np.array([0.025] * 3 + [math.radians(4.0)] * 3)  # [m, rad] per axis
SEED = 20260517


def generate(seed: int = SEED) -> np.ndarray:
    """Samples (n, 7): t, vx, vy, vz, wx, wy, wz."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / RATE
    n = int(round(DURATION * RATE)) + 1
    twist = np.zeros((n, 6))
    peak = np.array([V_MAX] * 3 + [W_MAX] * 3)
    offset = np.zeros(6)  # integrated displacement of the gestures so far
    k = int(round(1.0 * RATE))  # one second of stillness first
    while k < n:
        length = int(round(rng.uniform(0.8, 2.5) * RATE))
        axis = rng.choice(6, p=[0.22, 0.22, 0.22, 0.11, 0.11, 0.12])
        direction = 0.1 * rng.uniform(-1.0, 1.0, 6)  # cross-talk
        sign = rng.choice([-1.0, 1.0])
        if abs(offset[axis]) > 0.5 * BUDGET[axis]:
            sign = -math.copysign(1.0, offset[axis])
        direction[axis] = sign
        scale = rng.uniform(0.4, 1.0) * peak
        # keep every axis inside its budget: shrink the gesture if it would leave it
        bump = np.sin(math.pi * np.arange(length) / length) ** 2
        travel = direction * scale * bump.sum() * dt
        room = np.where(
            np.sign(travel) == np.sign(offset), BUDGET - np.abs(offset), BUDGET + np.abs(offset)
        )
        shrink = min(
            1.0,
            float(
                np.min(
                    np.where(np.abs(travel) > 0, room / np.maximum(np.abs(travel), 1e-12), np.inf)
                )
            ),
        )
        end = min(n, k + length)
        twist[k:end] = shrink * (direction * scale)[None, :] * bump[: end - k, None]
        offset += twist[k:end].sum(axis=0) * dt
        k = end + int(round(rng.uniform(0.3, 1.5) * RATE))
    t = np.arange(n) * dt
    twist[-1] = 0.0
    return np.column_stack([t, twist])


def main() -> None:
    path = Path(__file__).with_name("operator_stream.csv")
    samples = generate()
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", "vx", "vy", "vz", "wx", "wy", "wz"])
        for row in samples:
            writer.writerow([f"{row[0]:.2f}"] + [f"{x:.6g}" for x in row[1:]])
    offset = samples[:, 1:].sum(axis=0) / RATE
    print(f"wrote {path} ({len(samples)} rows); final offset {np.round(offset, 4).tolist()}")


if __name__ == "__main__":
    main()
