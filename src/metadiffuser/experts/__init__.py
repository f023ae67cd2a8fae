"""Ground-truth-conditioned SAC experts of the MuJoCo families: training, export, loading."""
