"""Robot side: Panda model, base-pose sampling, IK along the limb path, the executor action, the mock Franka driver, the launcher and the operator client."""
