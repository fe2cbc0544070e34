"""What every version keeps besides its learner: held-out samples per class (with their people), and
the open-set threshold fitted on them at commit. Used by teaching, the lifecycle operations and erasure."""
