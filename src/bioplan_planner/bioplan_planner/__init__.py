"""Biomechanically safe limb trajectory planning: OMPL BIT* then SciPy SLSQP, the planner node and its benchmark."""
