"""Command line of ``bilateral bench`` (the suite of :mod:`bilateral.studies.bench`)."""

from __future__ import annotations

import sys
import time

from bilateral.control import CONTROLLERS


def add_bench(sub, engine) -> None:
    from bilateral.studies.bench import CASES, NETWORKS_MS, VERSION
    bp = sub.add_parser("bench", help=f"the benchmark {VERSION}: every case x network profile x controller, one "
                                      "table (bench.csv, bench.md) and a figure; hidden variants with --variants")
    bp.add_argument("--case", action="append", choices=list(CASES), help="run only this case (repeatable)")
    bp.add_argument("--network", action="append", type=float, metavar="MS",
                    help=f"run only this network profile, by its one-way delay in ms: "
                         f"{', '.join(f'{d:g}' for d in NETWORKS_MS)} (repeatable)")
    bp.add_argument("--controller", action="append", choices=list(CONTROLLERS),
                    help="run only this controller (repeatable; default: every registered one)")
    bp.add_argument("--variants", type=int, default=0, metavar="N",
                    help="also N hidden variants of every case (randomised robots, environment, delays) and how far "
                         "each ranking holds in them")
    bp.add_argument("--seed", type=int, default=0, help="seed of the hidden variants (default 0)")
    bp.add_argument("--workers", type=int, help="local processes (default: all cores)")
    bp.add_argument("--cluster", metavar="ADDRESS", help="run on this Dask scheduler (e.g. tcp://host:8786)")
    bp.add_argument("--no-zwidth", action="store_true",
                    help="skip the largest stable stiffness (the linearised loops' Z-width; needs bilateral[analysis])")
    bp.add_argument("--out", default="results/bench", help="output directory (default results/bench)")
    bp.add_argument("--no-figures", action="store_true", help="skip the figure")
    bp.add_argument("--format", action="append", choices=("parquet", "mat"), default=[], dest="formats",
                    help="also write bench.csv as Parquet or MATLAB .mat (repeatable)")
    engine(bp)


def bench(args) -> int:
    from bilateral.studies.bench import BenchError, format_summary, run_bench
    from bilateral.studies.pool import connect_dask
    from bilateral.studies.study import Progress
    t0 = time.perf_counter()
    bar = None

    def progress(done, total):
        nonlocal bar
        bar = bar or Progress(f"bench: {total} runs and Z-widths")
        bar(done / total if total else 1.0)
    try:
        if args.workers is not None and args.workers < 1:
            raise BenchError(f"--workers must be ≥ 1 (got {args.workers})")
        if args.seed < 0:
            raise BenchError(f"--seed must be ≥ 0 (got {args.seed})")
        client = connect_dask(args.cluster, BenchError) if args.cluster else None
        out = run_bench(args.out, cases=args.case, networks=args.network, controllers=args.controller,
                        variants=args.variants, seed=args.seed, workers=args.workers, client=client,
                        zwidth=not args.no_zwidth, figures=not args.no_figures, formats=args.formats,
                        engine=args.engine, progress=progress)
        if bar:
            bar.done()
    except BenchError as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    cases = list(dict.fromkeys(r["case"] for r in out.rows))
    nets = list(dict.fromkeys(float(r["network_ms"]) for r in out.rows))
    names = list(dict.fromkeys(r["controller"] for r in out.rows))
    print(format_summary(out.rows, cases, nets, names, out.ranking))
    print(f"wrote {', '.join(str(f) for f in out.files)}")
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    invalid = [r for r in out.rows if r["status"] == "invalid"]
    if invalid:
        print(f"bilateral: error: {len(invalid)} runs could not be built (the first, {invalid[0]['case']} with "
              f"{invalid[0]['controller']}: {invalid[0]['cause']})", file=sys.stderr)
        return 1
    return 0
