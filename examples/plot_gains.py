"""
Changing a gain
===============

Every gain is a scenario key (see *Every scenario key*). Here the force gain ``k_F`` of the proposed controller
(eq. (37)) is scaled and the force error of the time-varying phase compared: a larger gain pulls
f_h + β f_e to zero faster.
"""

import matplotlib.pyplot as plt
import numpy as np

import bilateral as bl

gains = (5.0, 20.0, 80.0)
fig, ax = plt.subplots(figsize=(7, 3.5))
for k_F in gains:
    sc = bl.load_scenario("paper", {"controllers.proposed.k_F": k_F, "simulation.duration_s": 4.0,
                                    "phases": [{"name": "all", "start_s": 0.0, "end_s": 4.0}]})
    res = bl.simulate(sc.system, sc.controller("proposed"), sc.options)
    ax.semilogy(res.t, np.linalg.norm(res["e_F"], axis=1), label=f"k_F = {k_F:g}")
ax.set_xlabel("t [s]")
ax.set_ylabel("‖e_F‖ [N]")
ax.grid(alpha=0.3, which="both")
ax.legend()
fig.tight_layout()
