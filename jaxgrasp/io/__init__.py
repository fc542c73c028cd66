"""Files in and out: grasp cases, experiment configs, resumable sweeps, progress
bars."""
