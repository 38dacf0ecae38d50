"""Studies built on simulations: scenario files, sweeps, metrics, the paper's claims, figures."""
