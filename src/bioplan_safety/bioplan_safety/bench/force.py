"""Benchmark of the biomechanical core (a script, not a test).

``ros2 run bioplan_safety force_bench [--json FILE] [--batch N] [--scalar N] [--seed S]``

Measures configurations per second for each force model, scalar (one call per configuration,
the OMPL validity-checker path) and batched (one call for N configurations), the same for the
safety evaluation and measured mode, collision checks per second (yes/no, signed distance,
clearance), and the warm-started limb IK. Prints a table and writes the JSON if asked.
Timing uses the best of ``--repeat`` runs (least disturbed by the shared 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Callable, List, Optional

import numpy as np

from bioplan_safety.biomech import (
    DEFAULT_FORCE_MODEL, FORCE_MODELS, ArmModel, CollisionModel, evaluate_safety,
    evaluate_safety_batch, grasp_pose, limb_ik, solve_measured, solve_measured_batch,
    solve_reactions, solve_reactions_batch,
)
from bioplan_safety.monitor.core import MonitorParams


def _best(fn: Callable[[], None], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(batch: int = 100_000, scalar: int = 5_000, repeat: int = 3, seed: int = 0) -> dict:
    """Run every measurement; returns {"rows": [...], "meta": {...}}."""
    arm = ArmModel.default()
    rng = np.random.default_rng(seed)
    thb = rng.uniform(arm.lower, arm.upper, size=(batch, 5))
    ths = [t for t in thb[:scalar]]
    wrb = rng.normal(scale=20.0, size=(batch, 6))
    rows: List[dict] = []

    def add(name: str, mode: str, n: int, seconds: float):
        rows.append(dict(name=name, mode=mode, n=n, seconds=seconds,
                         per_second=n / seconds, us_per_item=1e6 * seconds / n))

    for m in FORCE_MODELS:
        add(f"solve_reactions/{m}", "scalar", scalar,
            _best(lambda: [solve_reactions(arm, t, m) for t in ths], repeat))
        add(f"solve_reactions/{m}", "batched", batch,
            _best(lambda: solve_reactions_batch(arm, thb, m), repeat))
    add("solve_measured", "scalar", scalar,
        _best(lambda: [solve_measured(arm, t, wrb[i]) for i, t in enumerate(ths)], repeat))
    add("solve_measured", "batched", batch, _best(lambda: solve_measured_batch(arm, thb, wrb), repeat))
    # baseline: the same rows without the ground's unknowns (about half of the uniform ROM
    # samples have the humerus on the ground and take the contact active set above)
    add("solve_measured/free arm", "scalar", scalar,
        _best(lambda: [solve_measured(arm, t, wrb[i], ground_support=False)
                       for i, t in enumerate(ths)], repeat))
    add("solve_measured/free arm", "batched", batch,
        _best(lambda: solve_measured_batch(arm, thb, wrb, ground_support=False), repeat))
    dm = DEFAULT_FORCE_MODEL
    add(f"evaluate_safety/{dm}", "scalar", scalar,
        _best(lambda: [evaluate_safety(arm, t, dm) for t in ths], repeat))
    add(f"evaluate_safety/{dm}", "batched", batch,
        _best(lambda: evaluate_safety_batch(arm, thb, dm), repeat))
    n_cond = min(batch, 20_000)
    add("condition (lazy, SVD)", "batched", n_cond,
        _best(lambda: solve_reactions_batch(arm, thb[:n_cond], dm).condition, repeat))

    cm = CollisionModel(arm)
    add("collision/is_collision_free", "scalar", scalar,
        _best(lambda: [cm.is_collision_free(t) for t in ths], repeat))
    add("collision/signed_distance", "scalar", scalar,
        _best(lambda: [cm.signed_distance(t) for t in ths], repeat))
    add("collision/clearance", "scalar", scalar,
        _best(lambda: [cm.clearance(t) for t in ths], repeat))

    add("grasp_pose", "scalar", scalar, _best(lambda: [grasp_pose(arm, t) for t in ths], repeat))
    # warm-started IK: targets from configurations 1e-4 rad away (one 1 kHz tick of motion)
    n_ik = min(scalar, 2000)
    targets = [grasp_pose(arm, t) for t in ths[:n_ik]]
    starts = [t + 1e-4 for t in ths[:n_ik]]
    add("limb_ik (warm, 1e-4 rad)", "scalar", n_ik,
        _best(lambda: [limb_ik(arm, T, s) for T, s in zip(targets, starts)], repeat))
    # The monitor's case: a grasp pose with 0.1 mm of sensor noise, which no arm configuration
    # fits exactly; the core's default step tolerance, the monitor's earlier one (1e-6) and its
    # current one (ik_step_tolerance).
    noisy = [T.copy() for T in targets]
    for T in noisy:
        T[:3, 3] += rng.normal(scale=1e-4, size=3)
    for tol in (1e-10, 1e-6, MonitorParams().ik_step_tolerance):
        add(f"limb_ik (noisy, tol {tol:g})", "scalar", n_ik,
            _best(lambda: [limb_ik(arm, T, s, tol=tol) for T, s in zip(noisy, starts)], repeat))
    # The Fig. 4 lift: arm nearly straight (elbow < 0.3 deg), where rotation and pronation share
    # an axis. Baseline grasp_tol=0 is the joint-step criterion alone, which creeps along that
    # null space to max_iter; the default also stops once the grasp no longer moves.
    straight = np.array(ths[:n_ik])
    straight[:, 3] = np.abs(rng.normal(scale=2e-3, size=n_ik))
    straight[:, 4] = -straight[:, 2]
    straight_noisy = [grasp_pose(arm, t) for t in straight]
    for T in straight_noisy:
        T[:3, 3] += rng.normal(scale=1e-4, size=3)
    straight_starts = [t + 1e-4 for t in straight]
    for label, grasp_tol in (("joint step only", 0.0), ("default", None)):
        add(f"limb_ik (straight, noisy, {label})", "scalar", n_ik,
            _best(lambda: [limb_ik(arm, T, s, tol=1e-6, grasp_tol=grasp_tol)
                           for T, s in zip(straight_noisy, straight_starts)], repeat))
    meta = dict(batch=batch, scalar=scalar, repeat=repeat, seed=seed,
                python=sys.version.split()[0], numpy=np.__version__,
                machine=platform.machine(), processor=platform.processor())
    return dict(rows=rows, meta=meta)


def format_table(result: dict) -> str:
    lines = [f"{'benchmark':42s} {'mode':8s} {'n':>8s} {'items/s':>12s} {'us/item':>9s}"]
    lines.append("-" * len(lines[0]))
    for r in result["rows"]:
        lines.append(f"{r['name']:42s} {r['mode']:8s} {r['n']:8d} {r['per_second']:12,.0f} "
                     f"{r['us_per_item']:9.2f}")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the results as JSON")
    ap.add_argument("--batch", type=int, default=100_000, help="batch size (default 100000)")
    ap.add_argument("--scalar", type=int, default=5_000, help="scalar calls (default 5000)")
    ap.add_argument("--repeat", type=int, default=3, help="best of R runs (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    result = run(args.batch, args.scalar, args.repeat, args.seed)
    print(format_table(result))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
