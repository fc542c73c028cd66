# %% [markdown]
# # A tour of jaxgrasp
#
# A Jupytext "percent" script: open it as a notebook (`jupytext --to ipynb`,
# or VS Code / Jupyter with jupytext) or run it as a script
# (`python experiments/tour.py`). It builds the paper's Table II grasp from the
# **stand-in** hand (the paper's hand geometry is unpublished), solves LP (29)
# and the conventional (6), looks at the internal forces, takes the gradient
# of rho* with respect to a contact position, and runs a small Fig. 6 sweep.
# `tests/test_tour.py` runs it top to bottom.

# %%
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgrasp  # noqa: E402

jaxgrasp.enable_cache()  # the program cache (README)
from jaxgrasp.robot import contacts, hand, objects  # noqa: E402
from jaxgrasp.paper import fig6
from jaxgrasp.sensitivity import rho_star  # noqa: E402

OUT = os.environ.get("TOUR_OUT", "experiments/results")
CM_POINTS = int(os.environ.get("TOUR_CM_POINTS", "41"))

# %% [markdown]
# ## The Table II grasp from the stand-in MJCF
# Thumb, index and middle fingertips on C1, C2, C3 of the 38 mm cylinder, at the
# hand's `table2` keyframe; the contacts, Jacobians and dJ/dq come from MJX.

# %%
h = hand.load_hand("kanazawa_standin")
cylinder = objects.parse_object_spec("cylinder:r=0.038,h=0.025")
q = jnp.asarray(h.mj.key("table2").qpos)
touch = contacts.posture_contacts(h, q, cylinder, fingers=(0, 1, 2), model="fpc")
print("contact points [mm]:\n", np.round(np.asarray(touch.contacts.position) * 1e3, 3))
print("fingertip gaps [m]:", np.asarray(touch.signed_distance))

# %% [markdown]
# ## LP (29) and the conventional (6)

# %%
uncertain = contacts.grasp_problem(touch.contacts, h, model="fpc", formulation="uncertain")
conventional = uncertain.replace(formulation=jaxgrasp.core.types.Formulation.CONVENTIONAL)
results = {name: jaxgrasp.solve(p) for name, p in
           [("(29) with uncertainty", uncertain), ("(6) conventional", conventional)]}
for name, solution in results.items():
    print(f"{name}: {solution.statuses[0].label}, rho* = {float(solution.rho):.4f}")
    print("  internal forces E gamma* [N]:\n", np.round(np.asarray(solution.readout.internal_wrenches), 4))

# %% [markdown]
# ## The gradient of rho* with respect to a contact position
# Envelope theorem through the LP value (no differentiation of the solver),
# checked here against central differences of `jaxgrasp.solve`'s rho*.
# The Table II grasp is mirror-symmetric (index and middle fingers), so its LP
# is degenerate: rho* has a kink there, and the envelope gradient is one of
# several one-sided (sub)gradients (it differed from the symmetric central
# difference by 1.1 % of its size). The gradient is only a gradient where the
# LP's solution is unique, so the check moves C2 by 1 mm along z, which breaks
# the symmetry; there the two agree to about 1e-8.

# %%
def rho_of_position(position):
    return rho_star(uncertain.replace(contacts=uncertain.contacts.replace(position=position)))


C2_MOVED = jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1e-3], [0.0, 0.0, 0.0]])  # off the kink
position = uncertain.contacts.position + C2_MOVED
gradient = np.asarray(jax.grad(rho_of_position)(position))
step = 1e-6
central = np.zeros_like(gradient)
for c in range(3):
    for a in range(3):
        e = np.zeros_like(gradient)
        e[c, a] = step
        up = jaxgrasp.solve(uncertain.replace(contacts=uncertain.contacts.replace(position=position + e)))
        down = jaxgrasp.solve(uncertain.replace(contacts=uncertain.contacts.replace(position=position - e)))
        central[c, a] = (float(up.rho) - float(down.rho)) / (2 * step)
print("d rho* / d position [1/m], envelope theorem:\n", np.round(gradient, 4))
print("central differences:\n", np.round(central, 4))
gradient_error = float(np.max(np.abs(gradient - central)) / np.max(np.abs(central)))
print(f"largest difference: {gradient_error:.1e} of the largest component")

# %% [markdown]
# ## A small Fig. 6 sweep
# Largest supportable load (= 1 / rho*(1 N), by homogeneity) against the largest
# CM deviation, for P_max = 0..3 mm, FPC and soft finger.

# %%
sweep = fig6.sweep(cm_points=CM_POINTS)
found = fig6.claims(sweep)
for claim in found:
    print(f"- {claim['claim']}: {claim['measured']} ({claim['holds']})")
os.makedirs(OUT, exist_ok=True)
from jaxgrasp.paper.plot import fig6_png  # noqa: E402

figure = os.path.join(OUT, "tour_fig6.png")
fig6_png(sweep, figure)
print("wrote", figure)
