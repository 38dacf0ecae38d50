"""The real two-site loop on this machine: two processes over loopback, Zenoh against plain UDP, 1 and 4 kHz.

Each case runs ``bilateral teleop paper`` (both sites, the proposed controller, simulated devices with compiled
plant steps) for ``--seconds`` and prints, per site: tick jitter (wake-up after the absolute deadline), compute
time per tick, the round trip (the slave's measurement sent → the command computed from it received) and the
missed deadlines (a tick that ends after the next deadline, or is skipped). The targets of the loop at 1 kHz:
p99 jitter < 200 µs, p99 round trip < 1 ms, missed < 0.1 %.

    python benchmarks/bench_teleop.py                      # 60 s per case: zenoh and udp at 1 and 4 kHz
    python benchmarks/bench_teleop.py --seconds 10 --rates 1000 --transports zenoh
    python benchmarks/bench_teleop.py --priorities 0 10     # the normal scheduler beside SCHED_FIFO (needs root)
    python benchmarks/bench_teleop.py --controllers proposed ndob-tdpa pp-tdpa   # site-local laws, the TDPA on
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_case(transport: str, rate: float, seconds: float, extra=(), controller: str = "proposed") -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-teleop-") as out:
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--transport", transport, "--rate-hz",
               str(rate), "--duration", str(seconds), "--out", out, "--controller", controller, "--no-figures", *extra]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        sites = {}
        for site in ("master", "slave"):
            f = Path(out) / f"{site}.timing.json"
            sites[site] = json.loads(f.read_text()) if f.exists() else None
        return {"transport": transport, "rate_hz": rate, "seconds": seconds, "wall_s": wall, "controller": controller,
                "exit": proc.returncode, "sites": sites, "stderr_tail": proc.stderr.strip().splitlines()[-3:]}


def fmt(v, key="p99_us"):
    return "-" if not v else f"{v[key]:.0f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0, 4000.0])
    ap.add_argument("--transports", nargs="+", default=["zenoh", "udp"])
    ap.add_argument("--priorities", type=int, nargs="+", default=[0],
                    help="teleop.realtime_priority of the sites' loops, one case each (0: the normal scheduler)")
    ap.add_argument("--controllers", nargs="+", default=["proposed"],
                    help="one case each (a site-local law runs a half at each site, its passivity layer on)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    rows = []
    print(f"{'controller':>10s} {'transport':>9s} {'rate':>6s} {'prio':>4s} {'site':>6s} {'jitter p50/p99/max µs':>22s} "
          f"{'compute p50/p99 µs':>19s} {'round trip p50/p99/max µs':>26s} {'missed':>14s} {'exit':>4s}")
    for rate in args.rates:
        for ctl, tr, prio in [(c, tr, prio) for c in args.controllers for tr in args.transports
                              for prio in args.priorities]:
            case = run_case(tr, rate, args.seconds, ["--set", f"teleop.realtime_priority={prio}"], ctl)
            case["realtime_priority"] = prio
            rows.append(case)
            for site in ("master", "slave"):
                s = case["sites"][site]
                if s is None:
                    print(f"{ctl:>10s} {tr:>9s} {rate:6.0f} {prio:4d} {site:>6s}  no timing summary: "
                          f"{case['stderr_tail']}")
                    continue
                j, c, r = s["jitter"], s["compute"], s["round_trip"]
                jit = f"{fmt(j, 'p50_us')}/{fmt(j)}/{fmt(j, 'max_us')}"
                rt = f"{fmt(r, 'p50_us')}/{fmt(r)}/{fmt(r, 'max_us')}" if r else "-"
                missed = f"{s['missed']} ({100 * s['missed_fraction']:.3f} %)"
                comp = fmt(c, 'p50_us') + '/' + fmt(c)
                print(f"{ctl:>10s} {tr:>9s} {rate:6.0f} {prio:4d} {site:>6s} {jit:>22s} {comp:>19s} {rt:>26s} "
                      f"{missed:>14s} {case['exit']:>4d}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
