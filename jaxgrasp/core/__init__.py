"""The grasp model of the paper: contact frames, friction cones (5), (19), the grasp
matrix, the REWS, the uncertainty margins (9)-(28), LP (29) / (6), and the small dense
linear algebra they are built with."""
