"""Minimal reproducer of issue 16: BIT* SIGSEGV with bioplan's objective, outside any node.

    python bitstar_prune_repro.py {legacy|self_positive|ours|pathlength} SEED START GOAL [ITERATIONS]
    (START, GOAL: 5 comma-separated rad; ITERATIONS: BIT* iterations, default ITERATIONS)

Plans one start/goal pair with OMPL's BIT* on the arm's joint space, with the planner's own
validity checker and batched motion validator, and one of three objectives:

- ``legacy``: bioplan's grasp-path objective with the heuristic as it was before the fix,
  ``2*acos(|q_a . q_b|)`` on unit quaternions.  For some states ``q . q`` rounds to 1 - 1 ulp and
  the heuristic of a state to itself is ~3e-8 instead of 0.  BIT* prunes an in-tree vertex v
  when ``g(v) + h(v, goal) > g(goal)`` (ImplicitGraph::canVertexBeDisconnected), so with
  ``h(goal, goal) > 0`` the first prune after a solution removes the goal, and publishing the
  solution walks freed vertices (``bestPathFromGoalToStart``): SIGSEGV.  Whether FK rounds that
  way depends on the machine's BLAS kernel (on some the legacy run plans without a crash);
- ``self_positive``: our heuristic plus 3e-8, i.e. the legacy defect ``h(s, s) > 0`` on every
  machine: SIGSEGV within the first iterations on both former crash pairs;
- ``ours``: the objective of ``bioplan_planner.mp`` (exact 0 on equal states, ``atan2`` angle,
  lowered by a relative 1e-9 below the dense motion cost);
- ``pathlength``: OMPL's own ``PathLengthOptimizationObjective`` (joint-space length, the same
  function as heuristic and as motion cost), i.e. OMPL alone.

Prints ``ok <cost>`` and exits 0 when the planner returns; the test runs it in a subprocess.
"""

import math
import sys

import numpy as np

from bioplan_planner.blas_threads import limit_blas_threads
from bioplan_planner import mp
from bioplan_planner.limb_planner import SafetyProblem
from bioplan_safety.biomech import ArmModel
from bioplan_safety.robot.transforms import quaternion_from_matrix

#: (start, goal) [rad] that crashed BIT* before the fix: the issue's operator request, and one
#: found among 40 random valid pairs (random_pairs seed 1, pair 14) by the same mechanism.
FORMER_CRASH_PAIRS = [
    ([-0.9629081263898035, 1.5174869944268465, -0.20067906226177556, 1.565552845164059,
      0.6411044613163666],
     [1.1508307710122978, 1.5400440839571914, -0.19747666161103328, 1.6106081568452235,
      -0.7033615029592378]),
    ([-0.30232265083223986, 1.7742856553164525, -1.0213844895022302, 0.637462429425066,
      -0.0167390889096517],
     [1.140272586627024, 1.232150759332979, -0.05964543113592358, 0.5580638178858723,
      0.77794314483999]),
]


#: BIT* iterations per run: ``self_positive`` crashes within the first 10 on both
#: FORMER_CRASH_PAIRS (seeds 1 and 2), and ``ours`` has an exact solution after 10.
ITERATIONS = 100


def legacy_heuristic_objective(ob, problem, n):
    base = mp._make_objective_class(ob)

    class Legacy(base):
        def motionCostHeuristic(self, s1, s2):
            qa = self._q(tuple(s1[0:n]))
            qb = self._q(tuple(s2[0:n]))
            d = math.dist(qa[:3], qb[:3])
            dot = abs(sum(x * y for x, y in zip(qa[3:], qb[3:])))
            return ob.Cost(d + 2.0 * math.acos(min(1.0, dot)))

        def _q(self, key):
            T = problem.fk(np.asarray(key, float)[None])[0]
            return tuple(T[:3, 3]) + tuple(float(x) for x in quaternion_from_matrix(T[:3, :3]))

    return Legacy


def self_positive_heuristic_objective(ob, problem, n):
    """Our objective with the legacy heuristic's defect made explicit: ``h(s, s) = 3e-8 > 0``.

    The legacy formula is only positive on a state with itself where the FK's round-off makes
    ``q . q`` 1 - 1 ulp, which depends on the BLAS kernel of the machine; this states the defect
    itself, the same on every machine.
    """
    base = mp._make_objective_class(ob)

    class SelfPositive(base):
        def motionCostHeuristic(self, s1, s2):
            return ob.Cost(super().motionCostHeuristic(s1, s2).value() + 3e-8)

    return SelfPositive


def plan(kind: str, seed: int, start: np.ndarray, goal: np.ndarray,
         iterations: int = ITERATIONS) -> float:
    """Plan with BIT* for a fixed number of its iterations (not a wall-clock budget).

    OMPL's sampler is seeded and every check is deterministic, so a run is the same sequence of
    operations on any machine, however loaded: the crash, or its absence, is reproducible.
    """
    ob, og, ou = mp._ompl()
    problem = SafetyProblem(ArmModel.default('right'))
    n = 5
    mp._set_seed(ou, seed)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(problem.lower[i]))
        bounds.setHigh(i, float(problem.upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(
        lambda s: bool(problem.valid_batch(np.asarray(s[0:n], float)[None])[0]))
    si.setMotionValidator(mp._make_motion_validator_class(ob)(si, problem, n, math.radians(1)))
    si.setup()
    if kind == 'pathlength':
        objective = ob.PathLengthOptimizationObjective(si)
    elif kind == 'legacy':
        objective = legacy_heuristic_objective(ob, problem, n)(si, problem, n, 1.0, 1.0,
                                                               math.radians(1))
    elif kind == 'self_positive':
        objective = self_positive_heuristic_objective(ob, problem, n)(si, problem, n, 1.0, 1.0,
                                                                     math.radians(1))
    else:
        objective = mp.GraspPathObjective(si, problem, n)
    pdef = ob.ProblemDefinition(si)
    s, g = si.allocState(), si.allocState()
    for i in range(n):
        s[i], g[i] = float(start[i]), float(goal[i])
    pdef.setStartAndGoalStates(s, g)
    pdef.setOptimizationObjective(objective)
    planner = og.BITstar(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    planner.solve(ob.PlannerTerminationCondition(lambda: planner.numIterations() >= iterations))
    if not pdef.hasExactSolution():
        raise SystemExit('no exact solution')
    return float(pdef.getSolutionPath().cost(objective).value())


def main(argv) -> int:
    limit_blas_threads(1)
    kind, seed = argv[0], int(argv[1])
    iterations = int(argv[4]) if len(argv) > 4 else ITERATIONS
    start = np.array([float(x) for x in argv[2].split(',')])
    goal = np.array([float(x) for x in argv[3].split(',')])
    print(f'ok {plan(kind, seed, start, goal, iterations):.6f}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
