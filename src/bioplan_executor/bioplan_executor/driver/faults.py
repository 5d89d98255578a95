"""Fault injection: a clean sample turned into what a faulty driver would publish (ROS-free).

The faults (:class:`~bioplan_executor.driver.params.FaultParams`) are the ones the safety monitor
and the executor must detect: NaN torques, frozen, delayed or out-of-order stamps, a Jacobian
stamped apart from its state or not published, total silence. The user stop is not injected
here: it holds the robot (:mod:`.modes`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

import numpy as np

from .params import FaultParams

if TYPE_CHECKING:  # the sample's type only
    from .sensor import RobotSample

__all__ = ['PublishPlan', 'FaultInjector']


@dataclass
class PublishPlan:
    """What the node publishes this cycle (faults decide)."""

    state: bool = True
    jacobian: bool = True
    state_stamp_ns: int = 0
    jacobian_stamp_ns: int = 0


class FaultInjector:
    """Turns a clean sample into what a faulty driver would publish (stamps, NaN, drops)."""

    def __init__(self):
        self._frozen_ns: Optional[int] = None
        self._cycle = 0

    def apply(self, faults: FaultParams, sample: RobotSample, period_ns: int) -> PublishPlan:
        """Mutates ``sample.tau_J``/``tau_ext`` for NaN faults; returns the stamps and drops."""
        self._cycle += 1
        plan = PublishPlan()
        if faults.silence:
            plan.state = plan.jacobian = False
        stamp = sample.stamp_ns
        if faults.freeze_stamp:
            if self._frozen_ns is None:
                self._frozen_ns = stamp
            stamp = self._frozen_ns
        else:
            self._frozen_ns = None
        stamp -= int(faults.stamp_delay_ms * 1e6)
        if faults.out_of_order and self._cycle % 2 == 0:
            stamp -= 2 * period_ns
        plan.state_stamp_ns = stamp
        plan.jacobian_stamp_ns = stamp + int(faults.jacobian_stamp_offset_ms * 1e6)
        if faults.drop_jacobian:
            plan.jacobian = False
        if faults.nan_tau:
            if faults.nan_joint < 0:
                sample.tau_J[:] = np.nan
                sample.tau_ext[:] = np.nan
            else:
                sample.tau_J[faults.nan_joint] = np.nan
                sample.tau_ext[faults.nan_joint] = np.nan
        return plan
