"""Training runs: the loop, run state and checkpoints, run directories, records, guards,
evaluation, resources."""
