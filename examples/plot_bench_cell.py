"""
A corner of the benchmark
=========================

The benchmark of :mod:`bilateral.studies.bench` from Python: two controllers on the paper's contact case at
0 and 100 ms one way, with the jitter and loss of the suite's profiles. A centralised controller at the
master's site dies of the delay; a site-local passive law does not.
"""

import tempfile

import matplotlib.pyplot as plt

from bilateral.studies.bench import markdown_tables, plot_bench, run_bench

out = run_bench(tempfile.mkdtemp(), cases=["contact"], networks=[0.0, 100.0], controllers=["proposed", "pp-tdpa"],
                zwidth=False, figures=False, workers=1)
for r in out.rows:
    print(r["controller"], r["network_ms"], r["status"], r["stop_time_s"] or f"RMS e_P {float(r['e_P_rms_m']):.3g} m")

# %%
# The same cells as the benchmark's figure draws them:
png = plot_bench(out.rows, ["contact"], [0.0, 100.0], ["proposed", "pp-tdpa"], tempfile.mktemp(suffix=".png"))
fig, ax = plt.subplots(figsize=(6, 3))
ax.imshow(plt.imread(png))
ax.axis("off")
print(markdown_tables(out.rows, ["contact"], [0.0, 100.0], ["proposed", "pp-tdpa"]).split("## contact")[1])
