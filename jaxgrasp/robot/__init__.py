"""Where grasps come from: MJCF hands through MuJoCo MJX, inverse kinematics,
objects queried in JAX, and the contacts of a posture on an object."""
