"""The executor's Recover action (resume, retreat, recover, release): a part of ExecutorNode.

:class:`RecoveryActions` is mixed into :class:`~bioplan_executor.execution.node.ExecutorNode`; it
uses the node's shared motion runner (one motion at a time, the same supervision as execute)
and :mod:`recovery_core` for the admission rules and the trajectories.
"""
from __future__ import annotations

import time

import numpy as np

from bioplan_msgs.action import Recover
from bioplan_msgs.msg import LimbTrajectory, RobotPlan
from bioplan_msgs.srv import PlanLimbTrajectory
from std_srvs.srv import Trigger
from bioplan_safety import names
from bioplan_safety.ros.convert import from_joint_trajectory, from_pose
from bioplan_safety.ros.services import ServiceCallError, call_service, code_name
from bioplan_executor.execution.core import (ExecutionError, ExecutionSupervisor,
                                             build_execution_trajectory, effective_speed_scale,
                                             reorder_joints)
from bioplan_executor.execution.recovery_core import HeldContext, RecoveryObservation, admit
from bioplan_executor.execution.node_io import StoredPlan


__all__ = ['MODE_NAMES', 'RecoveryActions']

MODE_NAMES = {Recover.Goal.RESUME: 'resume', Recover.Goal.RETREAT: 'retreat',
               Recover.Goal.RECOVER: 'recover', Recover.Goal.RELEASE: 'release'}


class RecoveryActions:
    """The Recover action's handlers (see :mod:`bioplan_executor.execution.node`)."""

    def _held_context(self, plan_id: str, stored: StoredPlan) -> HeldContext:
        """recovery_core.HeldContext of a stored plan (the base, the hold and both paths)."""
        arm = self._arm(stored.limb)
        joints, _, thetas, _ = from_joint_trajectory(stored.limb.trajectory)
        limb = np.array([reorder_joints(joints, row, arm.joint_names) for row in thetas]).reshape(-1, 5)
        return HeldContext(plan_id=plan_id, side=stored.limb.side or 'right',
                           wMb=from_pose(stored.robot.base_pose.pose),
                           eMg=from_pose(stored.robot.hand_to_grasp),
                           robot_path=np.asarray(stored.trajectory.positions, dtype=float),
                           limb_path=limb, joint_names=tuple(stored.trajectory.joint_names),
                           arm=arm)

    def _on_recover(self, goal_handle):
        return self._serve_motion(goal_handle, Recover.Result(), 'recovery', self._run_recovery,
                                  Recover.Feedback)

    def _recovery_observation(self, joints) -> RecoveryObservation:
        p = self.params
        obs = self._observe_after_startup(joints)
        if not (obs.monitor_age <= p.monitor_timeout and obs.driver_age <= p.driver_timeout):
            time.sleep(p.supervise_period)   # staleness is confirmed over two ticks (execution.core)
            obs, _ = self._observe(joints)
        status, age = self._status.latest()
        live = status is not None and age <= self.params.monitor_timeout
        limb = np.asarray(status.limb_joints, dtype=float) if live and len(status.limb_joints) == 5 else None
        return RecoveryObservation(
            monitor_live=live, driver_live=obs.q is not None and obs.driver_age <= self.params.driver_timeout,
            q=obs.q, dq=obs.dq, safety_state=obs.safety_state, safety_reason=obs.safety_reason,
            limb_joints=limb, ground_supported=bool(live and status.measured.ground_supported))

    def _trigger(self, name: str, code: str, what: str) -> str:
        """Call a std_srvs/Trigger service; ExecutionError(code) when it is not there or refuses."""
        try:
            timeout = 1.0 if self._shutdown.is_set() else self.params.service_timeout
            response = call_service(self, Trigger, name, Trigger.Request(),
                                    timeout=timeout, client_cache=self._client_cache)
        except ServiceCallError as exc:
            raise ExecutionError(code, f'{what}: {name} not available ({exc})') from exc
        if not response.success:
            raise ExecutionError(code, f'{what}: {response.message}')
        return response.message

    def _wait_status_clear(self, joints, timeout: float = 1.0) -> None:
        """After the recovery rule cleared a latch: wait for a status that is not STOP/FAULT (the
        driver accepts a trajectory only after one)."""
        deadline = time.monotonic() + timeout
        while True:
            obs, _ = self._observe(joints)
            if obs.safety_state is not None and obs.safety_state < 2 and obs.monitor_age < 0.1:
                return
            if time.monotonic() >= deadline:
                code = 'SAFETY_STOP' if obs.safety_state == 2 else 'SAFETY_FAULT'
                raise ExecutionError(code, f'the monitor latched again at once under the recovery rule: '
                                     f'{obs.safety_reason}')
            time.sleep(self.params.supervise_period)

    def _run_recovery(self, goal_handle, result, run) -> str:
        goal = goal_handle.request
        p = self.params
        mode = MODE_NAMES.get(int(goal.mode))
        if mode is None:
            raise ExecutionError('INVALID_ARGUMENT', f'unknown recovery mode {goal.mode} (0 resume, '
                                 '1 retreat, 2 recover, 3 release)')
        scale = effective_speed_scale(goal.speed_scale)
        held = self._held
        joints = held.joint_names if held is not None else tuple(self.panda.joint_names)
        run['names'] = joints
        self._start_deadman(goal)      # the goal's operator deadman, as for execute
        obs = self._recovery_observation(joints)
        target = None
        if mode in ('resume', 'retreat') and goal.plan_id and (held is None or goal.plan_id != held.plan_id):
            target = self._held_context(goal.plan_id, self._lookup(goal.plan_id))
        where = admit(mode, held, obs, self.recovery_params, target)
        ctx = target or held
        q_now = np.asarray(obs.q, dtype=float)
        stored = None
        if mode in ('resume', 'retreat'):
            motion = self._recovery.along_plan(mode, ctx, q_now, where[0])
            result.plan_id = ctx.plan_id
            self._held = ctx
        elif mode == 'recover':
            if obs.limb_joints is None:
                raise ExecutionError('NOT_READY', 'the monitor reports no limb configuration: '
                                     'wait for its status, then ask again')
            t0 = time.perf_counter()
            limb = self._plan_recovery_limb(goal, ctx, obs.limb_joints)
            arm = ctx.arm
            lnames, _, thetas, _ = from_joint_trajectory(limb.trajectory)
            thetas = np.array([reorder_joints(lnames, row, arm.joint_names) for row in thetas])
            motion = self._recovery.recover(ctx, q_now, arm, thetas)
            motion.planning_time = time.perf_counter() - t0
            robot = self._recovery_robot_plan(limb.plan_id, ctx, motion)
            stored = StoredPlan(limb, robot, motion.trajectory)
            with self._plans_lock:
                self._plans[limb.plan_id] = stored
            result.plan_id = limb.plan_id
        else:
            arm = ctx.arm
            motion = self._recovery.release(ctx, q_now, arm, obs.limb_joints if obs.limb_joints is not None
                                            else ctx.limb_path[0])
            result.plan_id = ctx.plan_id
        result.planning_time = float(motion.planning_time)
        result.waypoint_count = len(motion.trajectory.positions)
        trajectory = build_execution_trajectory(q_now, motion.trajectory, scale, self.panda.dq_max, p)
        if goal_handle.is_cancel_requested:
            raise ExecutionError('CANCELED', 'canceled before the motion started')
        if mode in ('retreat', 'recover'):
            # The monitor's recovery rule: clears a latched STOP, caps each force at
            # max(limit, its value now + tolerance) until end_recovery.
            self._trigger(names.MONITOR_START_RECOVERY_SERVICE, 'NO_MONITOR', 'the monitor\'s recovery rule')
            run['cleanup'].append(lambda: self._end_recovery())
            self._wait_status_clear(joints)
        if mode == 'release':
            self._trigger(names.GRIPPER_OPEN_SERVICE, 'NOT_READY', 'opening the gripper')
            if not self._wait_detached():
                raise ExecutionError('NOT_READY', 'the driver did not report the arm detached within '
                                     f'{self._gripper_timeout:.1f} s after opening the gripper')
            self._held = None
        if goal.record:
            self._start_recording(result)
            run['recording'] = True
        if stored is not None:   # the monitor and the driver learn the new path (same base, same hold)
            self._limb_pub.publish(stored.limb)
            self._robot_plan_pub.publish(stored.robot)
            self._held = self._held_context(result.plan_id, stored)
        obs2 = self._preflight(joints, self._observe(joints)[0])
        if float(np.max(np.abs(obs2.q - q_now))) > self.recovery_params.path_tolerance:
            raise ExecutionError('LIMB_MISMATCH', 'the robot moved while the recovery was planned')
        trajectory = build_execution_trajectory(obs2.q, motion.trajectory, scale, self.panda.dq_max, p)
        supervisor = ExecutionSupervisor(trajectory, p, self._deadman_timeout)
        run['supervisor'] = supervisor
        code, message = self._supervise(goal_handle, trajectory, supervisor, run)
        result.message = f'{mode}: {message}'
        return code

    def _end_recovery(self) -> None:
        try:
            self._trigger(names.MONITOR_END_RECOVERY_SERVICE, 'NO_MONITOR', 'ending the recovery rule')
        except ExecutionError as exc:
            self.get_logger().warn(f'{exc}')

    def _wait_detached(self) -> bool:
        deadline = time.monotonic() + self._gripper_timeout
        while time.monotonic() < deadline:
            self._grasp.poll()
            msg, _ = self._grasp.latest()
            if msg is not None and not msg.data:
                return True
            time.sleep(0.02)
        return False

    def _plan_recovery_limb(self, goal, ctx: HeldContext, limb_joints: np.ndarray) -> LimbTrajectory:
        """The planner's limb path from the monitor's limb configuration to the goal."""
        if not goal.goal_pose and len(goal.goal_joints) == 0:
            raise ExecutionError('INVALID_ARGUMENT', 'recover needs goal_pose or goal_joints')
        with self._plans_lock:
            held = self._plans.get(ctx.plan_id)
        request = PlanLimbTrajectory.Request(goal_pose=goal.goal_pose, side=ctx.side,
                                             force_model=held.limb.force_model if held else '')
        if held is not None:   # the same casualty as the plan that brought the arm here
            request.casualty = held.limb.casualty
        request.start_joints = [float(v) for v in limb_joints]
        request.goal_joints = [float(v) for v in goal.goal_joints]
        try:
            response = call_service(self, PlanLimbTrajectory, names.PLAN_LIMB_SERVICE, request,
                                    timeout=self._recover_plan_timeout, client_cache=self._client_cache)
        except ServiceCallError as exc:
            raise ExecutionError('NOT_READY', f'planner not available: {exc}') from exc
        if not response.success:
            raise ExecutionError(code_name(response.error_code), f'planner: {response.message}')
        response.trajectory.plan_id = response.plan_id
        return response.trajectory

    def _recovery_robot_plan(self, plan_id: str, ctx: HeldContext, motion) -> RobotPlan:
        msg = self._robot_plan_base(plan_id, ctx.wMb, ctx.eMg, motion.trajectory)
        msg.planning_time = float(motion.planning_time)
        return msg
