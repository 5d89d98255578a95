"""Issue 16's root cause: BIT* pruned its own goal because our heuristic said h(goal, goal) > 0.

The reproducer (``bitstar_prune_repro.py``) runs in a subprocess, so a SIGSEGV fails the test
instead of killing pytest.  The former crash pairs: the issue's operator request and one found
among 40 random valid pairs (seed 1) by the same mechanism.  Every run is bounded in BIT*
iterations with a seeded sampler, so it is the same computation on a loaded machine as on an
idle one.  The legacy heuristic itself (``legacy`` in the script) is positive on a state with
itself only where the FK's round-off makes ``q . q`` 1 - 1 ulp, which depends on the BLAS kernel;
the suite states the defect directly (``self_positive``), the script keeps both.
"""

import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from bioplan_safety.biomech import ArmModel

from bioplan_planner import mp
from bioplan_planner.limb_planner import SafetyProblem
from bioplan_planner.objective import dense_path, lower_bound, path_cost
from bioplan_planner.random_pairs import random_pairs

REPRO = os.path.join(os.path.dirname(__file__), 'bitstar_prune_repro.py')


def _run(kind, seed, start, goal):
    args = [sys.executable, REPRO, kind, str(seed), ','.join(map(repr, start)),
            ','.join(map(repr, goal))]
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('kind', ['ours', 'pathlength'])
@pytest.mark.parametrize('pair', [0, 1])
def test_former_crash_pairs_plan(repro, kind, pair):
    start, goal = repro.FORMER_CRASH_PAIRS[pair]
    for seed in (1, 2):
        out = _run(kind, seed, start, goal)
        assert out.returncode == 0, (kind, seed, out.returncode, out.stderr[-2000:])
        assert out.stdout.startswith('ok ') and math.isfinite(float(out.stdout.split()[1]))


@pytest.mark.parametrize('pair', [0, 1])
def test_a_heuristic_positive_on_equal_states_reproduces_the_sigsegv(repro, pair):
    # The root cause, kept visible: h(goal, goal) > 0 crashes OMPL 2.0.1's BIT* (pinned) on the
    # same problem that plans with our heuristic.  The runs are bounded in BIT* iterations, not
    # seconds, so the outcome does not depend on the machine's load.  If a future OMPL survives
    # it, this test says so and can go.
    start, goal = repro.FORMER_CRASH_PAIRS[pair]
    for seed in (1, 2):
        out = _run('self_positive', seed, start, goal)
        assert out.returncode == -signal.SIGSEGV, (seed, out.returncode, out.stdout,
                                                   out.stderr[-2000:])


@pytest.fixture(scope='module')
def objective():
    ob, _, _ = mp._ompl()
    problem = SafetyProblem(ArmModel.default('right'))
    space = ob.RealVectorStateSpace(5)
    bounds = ob.RealVectorBounds(5)
    for i in range(5):
        bounds.setLow(i, float(problem.lower[i]))
        bounds.setHigh(i, float(problem.upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setup()
    obj = mp.GraspPathObjective(si, problem, 5)

    def state(theta):
        s = si.allocState()
        for i in range(5):
            s[i] = float(theta[i])
        return s
    return obj, state, problem


def test_heuristic_is_zero_on_equal_states_and_below_the_motion_cost(objective, repro):
    obj, state, problem = objective
    pairs = random_pairs(problem, 150, seed=5)
    goals = [np.array(g) for _, g in repro.FORMER_CRASH_PAIRS] + [g for _, g in pairs]
    for g in goals:
        assert obj.motionCostHeuristic(state(g), state(g)).value() == 0.0
    rng = np.random.default_rng(0)
    worst = -math.inf
    for a, b in pairs:
        # long edges, and short ones where round-off matters most
        for bb in (b, a + 1e-7 * rng.standard_normal(5), a + 0.01 * rng.standard_normal(5)):
            bb = np.clip(bb, problem.lower, problem.upper)
            h = obj.motionCostHeuristic(state(a), state(bb)).value()
            c = obj.motionCost(state(a), state(bb)).value()
            assert h <= c, (a, bb, h, c)
            worst = max(worst, h - c)
            # and it is still the chord (informative), to within the slack
            T = problem.fk(np.stack([a, bb]))
            assert h == pytest.approx(lower_bound(T[0], T[1]), rel=1e-8, abs=1e-10)
    assert worst <= 0.0


def test_chord_bounds_every_dense_path(objective):
    # triangle inequality: the chord of a two-edge path is below the sum of the edge costs
    obj, state, problem = objective
    for a, b in random_pairs(problem, 50, seed=9):
        m = 0.5 * (a + b)
        h = obj.motionCostHeuristic(state(a), state(b)).value()
        c = path_cost(problem.fk(dense_path(np.stack([a, m, b]), math.radians(1)))).total
        assert h <= c
