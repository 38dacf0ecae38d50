"""
The paper's study in a few lines
================================

Run the shipped scenario ``paper`` (Section 5 of the paper) with the proposed controller and the baseline NFL,
and compare their position and force errors ‖e_P‖ = ‖x_m − α x_s‖ and ‖e_F‖ = ‖f_h + β f_e‖ over the three
disturbance phases of Table 3 (free, time-varying from 2 s, constant from 4 s).
"""

import matplotlib.pyplot as plt
import numpy as np

import bilateral as bl
from bilateral.studies.metrics import run_metrics

sc = bl.load_scenario("paper")
runs = {name: bl.simulate(sc.system, sc.controller(name), sc.options) for name in ("proposed", "baseline")}

fig, axs = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
for name, res in runs.items():
    axs[0].semilogy(res.t, np.linalg.norm(res["e_P"], axis=1), label=name)
    axs[1].semilogy(res.t, np.linalg.norm(res["e_F"], axis=1), label=name)
axs[0].set_ylabel("‖e_P‖ [m]")
axs[1].set_ylabel("‖e_F‖ [N]")
axs[1].set_xlabel("t [s]")
for ax in axs:
    for t in (2.0, 4.0):
        ax.axvline(t, color="0.6", lw=0.8)
    ax.grid(alpha=0.3, which="both")
axs[0].legend()
fig.tight_layout()

# %%
# The NDOBs of the proposed controller cancel the disturbances: its errors at the end of the constant phase
# are orders of magnitude below the baseline's.
for name, res in runs.items():
    end = run_metrics(res, sc.phases)["constant"]
    print(f"{name:9s} ‖e_P‖ at 6 s {end['e_P_end']:.2e} m, ‖e_F‖ {end['e_F_end']:.2e} N")
