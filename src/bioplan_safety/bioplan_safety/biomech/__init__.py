"""Biomechanical core of bioplan (ROS-free): arm model, reaction forces, safety, collision.

Public API (stable; other packages rely on these names)::

    from bioplan_safety.biomech import (
        ArmModel, CasualtyBody, JOINT_NAMES, reference_poses,
        arm_points, arm_points_batch, grasp_pose, grasp_pose_batch, limb_ik,
        FORCE_MODELS, DEFAULT_FORCE_MODEL, force_model, solve_reactions, solve_reactions_batch,
        solve_measured, solve_measured_batch, is_ground_supported,
        SafetyLimits, evaluate_safety, evaluate_safety_batch,
        CollisionModel, arm_urdf, build_pinocchio_model,
        BiomechError, UnknownModelError, InvalidArgumentError,
    )

Frames, joint conventions and the force-model sign conventions are documented in the
submodules :mod:`.model`, :mod:`.forces`, :mod:`.safety`, :mod:`.collision`; the distribution
models, one record each, in :mod:`.force_models`, the measured mode in :mod:`.measured`.
"""

from .errors import BiomechError, InvalidArgumentError, UnknownModelError, UnknownSideError
from .model import (
    GRAVITY,
    JOINT_NAMES,
    SIDES,
    ArmModel,
    CasualtyBody,
    arm_points,
    arm_points_batch,
    as_theta,
    as_thetas,
    grasp_pose,
    grasp_pose_batch,
    joint_axes_world,
    reference_poses,
    segment_frames,
)
from .force_models import (
    DEFAULT_FORCE_MODEL,
    DEFAULT_TRUE_FORCE_MODEL,
    FORCE_MODELS,
    MEASURED,
    PAPER_MODELS,
    ForceModel,
    check_model,
    force_model,
)
from .forces import (
    DEFAULT_GROUND_TOLERANCE,
    DEFAULT_SINGULAR_TOL,
    Reactions,
    ReactionsBatch,
    is_ground_supported,
    is_ground_supported_batch,
    solve_reactions,
    solve_reactions_batch,
)
from .measured import solve_measured, solve_measured_batch
from .safety import (
    LIMIT_NAMES,
    SafetyBatch,
    SafetyLimits,
    SafetyResult,
    evaluate_reactions,
    evaluate_safety,
    evaluate_safety_batch,
)
from .ik import grasp_frame_and_jacobian, limb_ik
from .collision import ARM_PARTS, BODY_PARTS, CollisionModel, segment_box_signed_distance
from .urdf import arm_urdf, build_pinocchio_model
