"""How many subtasks a 0.05 SR difference needs to be seen, from the exact McNemar test and from the
episode bootstrap of two runs.

1. Exact McNemar power. Of n paired subtasks a share psi flips (succeeds in one run only); an SR difference
   delta means that of the k flips each favours B with probability pi = (psi + delta) / (2 psi). The test
   at 5 % (``compare``'s ``p_mcnemar``) says B is better when c >= c_min(k), the smallest c with
   2 * BinomCDF(k - c; k, 1/2) < 0.05. So power(n) = sum_k Bin(k; n, psi) * P(Bin(k, pi) >= c_min(k)),
   exactly; the script prints the smallest n (in steps of 10) with power >= 0.8, for several psi.
2. The bootstrap of two runs (RUN_A RUN_B, e.g. the sample's oracle with and without VVD): the
   standard error of the SR difference is about half the 95 % interval's width / 1.96 at the runs' n0
   subtasks, and shrinks as 1 / sqrt(n) with the same episode structure; 80 % power to see delta needs
   delta >= (1.96 + 0.84) * SE, so n = n0 * ((1.96 + 0.84) * SE0 / delta)^2. The runs' own flip share
   psi goes into (1) as well.

Usage: python benchmarks/paired_power.py RUN_A RUN_B [--delta 0.05]. Ends with
``RESULT delta=... power=0.8 psi=... n_mcnemar=... n_bootstrap=...`` (psi and n_mcnemar for the runs'
flip share).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.stats import binom

from msgnav_replay.eval import compare_runs

ALPHA, POWER = 0.05, 0.8
Z_ALPHA, Z_POWER = 1.959964, 0.841621


def mcnemar_threshold(k: np.ndarray) -> np.ndarray:
    """c_min(k): the fewest B-only flips among k for which 2 * BinomCDF(k - c; k, 1/2) < ALPHA (k + 1 when
    none is)."""
    thresholds = np.full(k.shape, 0)
    for index, flips in enumerate(k):
        c = np.arange(flips + 1)
        rejects = 2.0 * binom.cdf(flips - c, flips, 0.5) < ALPHA
        thresholds[index] = c[rejects][0] if rejects.any() else flips + 1
    return thresholds


def mcnemar_power(n: int, psi: float, delta: float, thresholds: np.ndarray) -> float:
    """P(McNemar at ALPHA says B is better) with n subtasks, flip share psi and SR difference delta."""
    k = np.arange(n + 1)
    favour_b = (psi + delta) / (2.0 * psi)
    return float(np.sum(binom.pmf(k, n, psi) * binom.sf(thresholds[: n + 1] - 1, k, favour_b)))


def subtasks_for_power(psi: float, delta: float, thresholds: np.ndarray, largest: int) -> int | None:
    """The smallest n (a multiple of 10) whose McNemar power reaches POWER; None up to ``largest``."""
    for n in range(10, largest + 1, 10):
        if mcnemar_power(n, psi, delta, thresholds) >= POWER:
            return n
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    parser.add_argument("--delta", type=float, default=0.05)
    parser.add_argument("--largest", type=int, default=4000)
    args = parser.parse_args()
    thresholds = mcnemar_threshold(np.arange(args.largest + 1))

    comparison = compare_runs(args.run_a, args.run_b)
    sr = comparison.paired.metric("sr")
    n0 = sr.n_subtasks
    psi_runs = (sr.flips[0] + sr.flips[1]) / n0
    half_width = (sr.ci95[1] - sr.ci95[0]) / 2.0
    n_bootstrap = int(np.ceil(n0 * ((Z_ALPHA + Z_POWER) * half_width / Z_ALPHA / args.delta) ** 2))
    flips = f"flips {sr.flips[0]} A only + {sr.flips[1]} B only (psi = {psi_runs:.3f})"
    print(
        f"runs: {args.run_a} -> {args.run_b}: {n0} subtasks, {sr.n_episodes} episodes, "
        f"SR {sr.a:.4f} -> {sr.b:.4f}, {flips}, 95 % interval [{sr.ci95[0]:+.4f}, {sr.ci95[1]:+.4f}]"
    )
    print(
        f"bootstrap: SE {half_width / Z_ALPHA:.4f} at {n0} subtasks -> {n_bootstrap} subtasks for 80 % "
        f"power at delta {args.delta}"
    )
    print(f"exact McNemar, delta {args.delta}, 80 % power (two-sided 5 %):")
    psis = sorted({0.06, 0.1, 0.15, 0.2, 0.3, round(psi_runs, 3)})
    n_runs = None
    for psi in psis:
        if psi <= args.delta:
            continue
        n = subtasks_for_power(psi, args.delta, thresholds, args.largest)
        if psi == round(psi_runs, 3):
            n_runs = n
        print(f"  psi {psi:.3f} (flips per subtask): {n if n is not None else f'> {args.largest}'} subtasks")
    print(
        f"RESULT delta={args.delta} power={POWER} psi={psi_runs:.3f} n_mcnemar={n_runs} "
        f"n_bootstrap={n_bootstrap}"
    )


if __name__ == "__main__":
    main()
