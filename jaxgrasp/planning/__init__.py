"""Many grasps at once: sampled candidates, their ranking, and the posture search
where (29) has no solution."""
