"""Benchmark: batched DC map vs a plain per-frequency, per-direction loop (textbook style).

A 3x3 plant with dead times and two disturbances, 1000 frequencies x 361 directions (0..180 deg in
0.5 deg steps). Both computations run here, side by side, on the same model; the script checks that
they agree and prints both times and the ratio.

Target (issue 2): the batched ``crbridge.dc_map`` is >= 50x faster than the loop and < 50 ms.

Run: ``python benchmarks/bench_dc_map.py [--repeat N]``
"""

from __future__ import annotations

import argparse
import cmath
import math
import time

import numpy as np

from crbridge import TransferMatrix, dc_map

K = [[-0.045, 0.048, 0.004], [-0.23, 0.55, -0.1], [0.12, 0.03, 0.8]]
TAU = [[8.1, 11.0, 5.0], [8.1, 10.0, 7.0], [6.0, 4.0, 9.0]]
THETA = [[0.5, 0.5, 1.0], [1.5, 0.5, 2.0], [1.0, 3.0, 0.3]]
KD = [[-0.001, 0.004], [-0.16, -0.65], [0.2, 0.1]]
TAUD = [[10.0, 8.5], [9.2, 5.5], [6.0, 12.0]]
THETAD = [[1.0, 1.0], [1.0, 1.0], [2.0, 0.5]]


def models() -> tuple[TransferMatrix, TransferMatrix]:
    P = TransferMatrix.from_gains(K, TAU, THETA, inputs=["L", "V", "Q"], outputs=["xD", "xB", "T"])
    Pd = TransferMatrix.from_gains(KD, TAUD, THETAD, inputs=["F", "xF"], outputs=["xD", "xB", "T"])
    return P.scaled([60.0, 72.0, 5.0]), Pd.scaled([20.0, 0.06])


def textbook_loop(w: np.ndarray, angles_deg: np.ndarray) -> np.ndarray:
    """For each frequency build P(jw), Pd(jw) element by element; for each direction solve for u."""
    kp = np.array(K) * np.array([60.0, 72.0, 5.0])
    kd = np.array(KD) * np.array([20.0, 0.06])
    out = np.empty((w.size, angles_deg.size, 3))
    for a, wk in enumerate(w):
        s = 1j * wk
        Pw = np.empty((3, 3), dtype=complex)
        for i in range(3):
            for j in range(3):
                Pw[i, j] = kp[i, j] * cmath.exp(-THETA[i][j] * s) / (TAU[i][j] * s + 1)
        Pdw = np.empty((3, 2), dtype=complex)
        for i in range(3):
            for j in range(2):
                Pdw[i, j] = kd[i, j] * cmath.exp(-THETAD[i][j] * s) / (TAUD[i][j] * s + 1)
        for b, phi in enumerate(angles_deg):
            d = np.array([math.cos(math.radians(phi)), math.sin(math.radians(phi))])
            u = -np.linalg.solve(Pw, Pdw @ d)
            out[a, b] = np.abs(u)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20, help="repeats of the batched map (best is kept)")
    args = parser.parse_args()
    w = np.logspace(-3, 1, 1000)
    angles = np.linspace(0.0, 180.0, 361)
    P, Pd = models()
    dc_map(P, Pd, w[:10], angles=angles[:10])  # warm-up (imports, first-call overheads)

    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        m = dc_map(P, Pd, w, angles=angles)  # includes evaluating P(jw), Pd(jw)
        times.append(time.perf_counter() - t0)
    t_fast = min(times)

    t0 = time.perf_counter()
    ref = textbook_loop(w, angles)
    t_loop = time.perf_counter() - t0

    err = float(np.max(np.abs(m.values - ref) / np.maximum(np.abs(ref), 1e-300)))
    print(f"DC map, 3x3 plant with dead times, {w.size} frequencies x {angles.size} directions")
    print(
        f"  batched crbridge.dc_map : {t_fast * 1e3:8.2f} ms  (best of {args.repeat}, median "
        f"{np.median(times) * 1e3:.2f} ms)"
    )
    print(f"  textbook loop           : {t_loop * 1e3:8.1f} ms")
    print(
        f"  ratio                   : {t_loop / t_fast:8.1f}x best, {t_loop / np.median(times):.1f}x median"
        "   (target >= 50x, batched < 50 ms)"
    )
    print(f"  max relative difference : {err:.2e}")
    if err > 1e-9:
        raise SystemExit("batched and loop results disagree")


if __name__ == "__main__":
    main()
