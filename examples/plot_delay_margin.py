"""
The exact delay margin of a controller
======================================

:func:`bilateral.studies.analyse.analyse` linearises the sampled loop (both robots, the contacts, the controller
with its observers, the hold) with exact Jacobians and appends whole-tick delays as shift registers: the delay
at which the loop first becomes unstable is found without a Padé approximation. This needs the ``analysis``
extra (CasADi).
"""

import matplotlib.pyplot as plt
import numpy as np

from bilateral.studies.analyse import analyse

a = analyse("paper", ["proposed", "pp"], transparency=False, families=("split",))
for name, c in a.controllers.items():
    m = c.margins["split"]
    where = "stable for every delay" if m.every_delay else f"unstable from {m.ticks} ticks each way"
    print(f"{name:9s} spectral radius {c.radius:.6f}; {where}")

# %%
# The eigenvalues of each loop at its least delay (a site-local law always exchanges packets: one tick each
# way), inside the unit circle:
fig, ax = plt.subplots(figsize=(4.5, 4.5))
th = np.linspace(0, 2 * np.pi, 400)
ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8)
for name, c in a.controllers.items():
    z = np.linalg.eigvals((c.ideal or c.delayed).A)
    ax.plot(z.real, z.imag, "o", ms=3, label=name)
ax.set_aspect("equal")
ax.set_xlabel("Re z")
ax.set_ylabel("Im z")
ax.legend()
fig.tight_layout()
