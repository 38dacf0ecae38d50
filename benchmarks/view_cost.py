"""What the live view (``bilateral teleop --view``) costs the 1 kHz loop: runs with and without it, alternated.

Each pair runs ``bilateral teleop paper`` (both sites, the proposed controller, simulated devices) for
``--seconds`` over ``--transport``, once plain and once with ``--view --view-save`` (the viewer process follows
the site logs and streams them into an .rrd: the same work as streaming to a viewer, without a display), and
prints per run the missed deadlines and p99 jitter of both sites, then the medians of each kind side by side.

    python benchmarks/view_cost.py                       # 5 pairs of 10 s over UDP
    python benchmarks/view_cost.py --pairs 3 --seconds 30 --transport zenoh
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def run(transport: str, seconds: float, view: bool, flush_s: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="view-cost-") as out:
        cmd = [sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--transport", transport, "--duration",
               str(seconds), "--out", out, "--no-figures", "--set", f"teleop.log_flush_s={flush_s}"]
        if view:
            cmd += ["--view", "--view-save", str(Path(out) / "live.rrd")]
        p = subprocess.run(cmd, capture_output=True, text=True)
        sites = {s: json.loads((Path(out) / f"{s}.timing.json").read_text()) for s in ("master", "slave")
                 if (Path(out) / f"{s}.timing.json").exists()}
        streamed = [line for line in p.stderr.splitlines() if line.startswith("live view: streamed")]
    return {"view": view, "exit": p.returncode, "streamed": streamed[-1] if streamed else "",
            "missed": {s: v["missed"] for s, v in sites.items()}, "deadlines": {s: v["deadlines"] for s, v in sites.items()},
            "jitter_p99_us": {s: v["jitter"]["p99_us"] for s, v in sites.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--transport", default="udp", choices=("udp", "zenoh"))
    ap.add_argument("--log-flush-s", type=float, default=0.2, help="teleop.log_flush_s: the view's latency")
    a = ap.parse_args()
    runs = []
    for i in range(a.pairs):
        for view in ((False, True) if i % 2 == 0 else (True, False)):      # alternated: no drift favours one kind
            r = run(a.transport, a.seconds, view, a.log_flush_s)
            runs.append(r)
            print(f"pair {i + 1} {'with' if view else 'without'} the view: exit {r['exit']}, missed "
                  f"{r['missed']} of {r['deadlines']}, p99 jitter {r['jitter_p99_us']} µs {r['streamed']}", flush=True)
    for view in (False, True):
        rs = [r for r in runs if r["view"] == view]
        missed = [sum(r["missed"].values()) for r in rs]
        jit = [max(r["jitter_p99_us"].values()) for r in rs if r["jitter_p99_us"]]
        print(f"{'with' if view else 'without'} the view: missed deadlines (both sites) median {statistics.median(missed)} "
              f"(all: {missed}), p99 jitter median {statistics.median(jit):.0f} µs (all: {[round(j) for j in jit]})")


if __name__ == "__main__":
    main()
