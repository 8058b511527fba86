"""Derives the arctan polynomial of felis-core's kernels (`kernels.rs`, `ATAN_R`).

atan(t) = t + t z R(z), z = t^2, |t| <= tan(pi/8) after range reduction. R is fitted by weighted
least squares (relative error of atan) on Chebyshev nodes in 50-digit arithmetic, then checked in
double precision against mpmath's atan. Run: `pip install mpmath && python tools/atan_coefficients.py`.
"""

import random

import mpmath as mp
import numpy as np

mp.mp.dps = 50
Z = mp.tan(mp.pi / 8) ** 2
# The lowest degree at which the kernel's own test (`atan_is_accurate_everywhere`, dense samples
# where the error peaks, evaluated as the kernel does) finds nothing beyond 2 ulp: degree 9 gave
# 3 ulp at about 2 values per million just above tan(pi/8). This script's check below is coarser.
DEGREE = 10
NODES = 400


def r_exact(z: mp.mpf) -> mp.mpf:
    t = mp.sqrt(z)
    return (mp.atan(t) / t - 1) / z


def fit() -> list[float]:
    nodes = [Z / 2 * (1 + mp.cos(mp.pi * (k + 0.5) / NODES)) for k in range(NODES)]
    a = mp.matrix(NODES, DEGREE + 1)
    b = mp.matrix(NODES, 1)
    for i, z in enumerate(nodes):
        t = mp.sqrt(z)
        w = z * t / mp.atan(t)  # weight: d(atan)/dR relative to atan itself
        for j in range(DEGREE + 1):
            a[i, j] = w * z**j
        b[i] = w * r_exact(z)
    c = mp.qr_solve(a, b)[0]
    return [float(c[j]) for j in range(DEGREE + 1)]


def atan_double(x: float, coef: list[float]) -> float:
    ax = abs(x)
    big, mid = ax > 2.414213562373095, ax > 0.41421356237309503
    num = -1.0 if big else (ax - 1.0 if mid else ax)
    den = ax if big else (ax + 1.0 if mid else 1.0)
    offset = np.pi / 2 if big else (np.pi / 4 if mid else 0.0)
    tail = offset * (6.123233995736766e-17 / (np.pi / 2))
    t = num / den
    z = t * t
    p = coef[-1]
    for c in reversed(coef[:-1]):
        p = p * z + c
    return float(np.copysign(offset + ((t + t * (z * p)) + tail), x))


def main() -> None:
    coef = fit()
    print("const ATAN_R: [f64; %d] = [" % len(coef))
    for c in coef:
        print(f"    {c!r},")
    print("];")
    rng = random.Random(0)
    worst = 0
    for _ in range(100_000):
        x = 10 ** rng.uniform(-8, 8)
        ref = np.float64(float(mp.atan(mp.mpf(x))))
        got = np.float64(atan_double(x, coef))
        worst = max(worst, abs(int(got.view(np.int64)) - int(ref.view(np.int64))))
    print(f"// worst error against mpmath over 1e5 samples: {worst} ulp")


if __name__ == "__main__":
    main()
