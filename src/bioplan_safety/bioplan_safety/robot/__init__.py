"""The Panda model (Pinocchio), rigid transforms and the Franka CDR codec."""
