"""`biped-planner report | sweep | reproduce | bench`: offline tools (bags, studies, the benchmark)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..core.config import PROFILES


def cmd_report(args: argparse.Namespace) -> int:
    from ..bags.rosbag import BagError
    from .report import report

    try:
        written = report([Path(b) for b in args.bags], Path(args.out))
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for bag, files in written.items():
        print(f"{bag}: {len(files)} figures in {Path(args.out) / bag}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..core.config import load_paper_planner
    from ..core.planner import Planner
    from .studies import sweep

    results = sweep(Planner(params=load_paper_planner()), Path(args.out), Path(args.bag_dir))
    print(json.dumps([vars(r) for r in results], indent=1) if args.json else
          f"figures: {Path(args.out) / 'energy_vs_weight.png'}, {Path(args.out) / 'zmp_per_weight.png'}")
    return 0 if any(r.success for r in results) else 1


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .studies import reproduce, rewrite_results

    path = (rewrite_results(Path(args.out)) if args.reuse
            else reproduce(Path(args.out), Path(args.bag_dir), args.random_guesses))
    print(f"wrote {path}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """The benchmark, or only the node's memory figures (--node-memory)."""
    if args.node_memory is not None:
        from .memory import measure_node_memory

        figures = measure_node_memory(args.node_memory, progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps(figures, indent=1))
        return 0
    if args.node_walks is not None:
        from .walk_bench import measure_node_walks

        figures = measure_node_walks(args.node_walks, tuple(args.gait or ("two_phase", "three_phase")),
                                     progress=lambda s: print(s, file=sys.stderr, flush=True),
                                     cases=tuple(args.cases) if args.cases else None)
        print(json.dumps({**figures, "cases": {
            c: {g: {k: v for k, v in d.items() if k != "rows"} for g, d in case["gaits"].items()}
            for c, case in figures["cases"].items()}}, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(figures, indent=1))
        if args.markdown:
            from .walk_bench import write_section

            write_section(Path(args.markdown), figures)
        return 0
    if args.predictor is not None:
        return cmd_predictor_bench(args)
    if args.cancel is not None:
        from .cancel_bench import measure_node_cancel

        figures = measure_node_cancel(args.cancel, (args.gait or ["three_phase"])[0],
                                      progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps({k: v for k, v in figures.items() if k != "rows"}, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(figures, indent=1))
        return 0
    if args.replan is not None:
        from .replan_bench import measure_replan, write_section

        figures = measure_replan(args.replan, tuple(args.gait or ("two_phase", "three_phase")),
                                 progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps({**figures, "gaits": {g: {k: v for k, v in d.items() if k != "rows"}
                                               for g, d in figures["gaits"].items()}}, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(figures, indent=1))
        if args.markdown:
            write_section(Path(args.markdown), figures, "biped-planner " + " ".join(sys.argv[1:]))
        return 0
    if args.node_library is not None:
        from .latency import measure_node_library

        figures = measure_node_library(args.node_library, args.node_library_dir,
                                       tuple(args.gait or ("two_phase", "three_phase")), profile=args.profile or "",
                                       progress=lambda s: print(s, file=sys.stderr, flush=True))
        summary = {**figures, "gaits": {g: {k: v for k, v in d.items() if k != "rows"}
                                        for g, d in figures["gaits"].items()}}
        print(json.dumps(summary, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(figures, indent=1))
        return 0
    from .bench import main_bench

    return main_bench(args)


def cmd_predictor_bench(args: argparse.Namespace) -> int:
    """Issue 24's figures: the predictor's radius and the node's round trip with / without it."""
    from .predictor_bench import load, markdown, measure_node_predictor, radius_study, summarize, write_section

    def say(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    gaits = tuple(args.gait or ("two_phase", "three_phase"))
    radius = radius_study(load(args.node_library_dir), gaits, progress=say)
    figures = measure_node_predictor(args.predictor, gaits, library_dir=args.node_library_dir, progress=say)
    figures["radius"] = radius
    print(json.dumps(summarize(figures), indent=1, default=str))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=str))
    if args.markdown:
        write_section(Path(args.markdown), markdown(figures, radius, "biped-planner " + " ".join(sys.argv[1:])))
    return 0


def audit_bags(paths: list[str]) -> int:
    """`audit --bag`: each recorded plan or walk bag, every sample, under every criterion (id_audit.violations)."""
    import numpy as np

    from ..bags.rosbag import BagError
    from .id_audit import audit, bag_samples, violations

    failed = 0
    for path in paths:
        try:
            a = audit(bag_samples(path))
        except (BagError, OSError) as exc:
            print(f"{path}: not read ({exc})")
            failed += 1
            continue
        problems = violations(a)
        failed += bool(problems)
        newton, cop = np.max(np.abs(a.newton_residual)), 1e3 * np.max(np.abs(a.cop_error_m))
        print(f"{path}: {a.effort_error_n_m.shape[1]} samples; effort within {100 * a.worst_effort_share():.3f} % "
              f"of peak, Newton {newton:.3f} N, CoP {cop:.3f} mm, ZMP of the motion "
              f"{1e3 * np.nanmax(np.abs(a.zmp_motion_error_m)):.3f} mm, contacts accelerating "
              f"{np.max(a.contact_acceleration_m_s2, initial=0.0):.4f} m/s^2: "
              + ("; ".join(problems) if problems else "within every criterion"))
    return 1 if failed else 0


def cmd_audit(args: argparse.Namespace) -> int:
    if args.bag:
        return audit_bags(args.bag)
    from .audit_study import markdown, run_audit, write

    rows = run_audit(args.entries, args.walks, args.rate, args.seed,
                     progress=lambda s: print(s, file=sys.stderr, flush=True), study_walks=args.study_walks)
    command = (f"biped-planner audit --entries {args.entries} --walks {args.walks} --seed {args.seed}"
               + (" --study-walks" if args.study_walks else ""))
    if args.out:
        print(f"wrote {write(rows, Path(args.out), command + f' --out {args.out}')}")
    else:
        print(markdown(rows, command))
    return 0 if rows and not any(r.failures() for r in rows) else 1


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register the offline tools' sub-commands."""
    au = sub.add_parser("audit", help="Pinocchio's inverse dynamics of published plans and walks, every 1 kHz sample")
    au.add_argument("--entries", type=int, default=20, help="random library entries (and every slow-corner one)")
    au.add_argument("--walks", type=int, default=0, help="random one-segment walks inside the region")
    au.add_argument("--rate", type=float, default=1000.0, help="sample rate (Hz)")
    au.add_argument("--seed", type=int, default=0)
    au.add_argument("--out", default=None, help="write audit.md and audit.json here (e.g. docs/audit)")
    au.add_argument("--study-walks", action="store_true", help="and docs/walking.md's walks, both gaits")
    au.add_argument("--bag", action="append", default=[], metavar="BAG",
                    help="audit this recorded plan or walk bag instead (repeatable); exit 1 when one fails")
    au.set_defaults(func=cmd_audit)
    rep = sub.add_parser("report", help="draw the figures of recorded plan bags (no re-solving)")
    rep.add_argument("bags", nargs="+")
    rep.add_argument("--out", required=True)
    rep.set_defaults(func=cmd_report)
    sw = sub.add_parser("sweep", help="both gaits for w in {0, 0.25, 0.5, 0.75, 1}: bags and figs. 12-13")
    sw.add_argument("--out", default="sweep")
    sw.add_argument("--bag-dir", default="bags")
    sw.add_argument("--json", action="store_true")
    sw.set_defaults(func=cmd_sweep)
    rp = sub.add_parser("reproduce", help="the paper's study: both gaits, random guesses, sweep, results.md")
    rp.add_argument("--out", default="docs")
    rp.add_argument("--bag-dir", default="bags")
    rp.add_argument("--random-guesses", type=int, default=10)
    rp.add_argument("--reuse", action="store_true", help="rewrite results.md from results.json and its bags")
    rp.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("bench", help="benchmark: NLP size, build, default/random/warm-start solves, baseline")
    b.add_argument("--json", default=None, help="also write the JSON report here")
    b.add_argument("--markdown", default=None, help="also write a Markdown table here (docs/benchmark.md)")
    b.add_argument("--repeats", type=int, default=5)
    b.add_argument("--random-guesses", type=int, default=10)
    b.add_argument("--baseline-time-limit", type=float, default=300.0, help="s")
    b.add_argument("--intervals", type=int, default=None, help="collocation intervals per phase (tiny runs)")
    b.add_argument("--gait", action="append", choices=("two_phase", "three_phase"))
    b.add_argument("--node-latency", type=int, default=0, metavar="N",
                   help="only measure what the node adds to a solve, over N calls (needs rclpy)")
    b.add_argument("--node-memory", type=int, default=None, metavar="N",
                   help="only measure the node's resident memory (gaits built, paper case, largest request, N plans)")
    b.add_argument("--node-walks", type=int, default=None, metavar="N",
                   help="only the node's walk round trip: N seeded two-segment walks per gait through ~/plan_walk")
    b.add_argument("--cases", nargs="+", choices=("stored", "nearest", "asked"), default=None,
                   help="--node-walks: only these cases (stored gaits, nearest stored gait, as asked; default all)")
    b.add_argument("--node-library", type=int, default=None, metavar="N",
                   help="only measure the node's round trip with its gait library: N random reachable requests "
                        "per gait and N grid points (needs rclpy)")
    b.add_argument("--predictor", type=int, default=None, metavar="N",
                   help="only issue 24's figures: the predictor's radius, then N random requests per gait through "
                        "the node with and without the predictor, against cold solves (--markdown: its section)")
    b.add_argument("--cancel", type=int, default=None, metavar="N",
                   help="only the node's cancel latency: N goals, each cancelled at a random moment of its solve, "
                        "against README's 200 ms (--gait: the first, default three_phase)")
    b.add_argument("--replan", type=int, default=None, metavar="N",
                   help="only the latency of one re-plan from a measured state (issue 36): N perturbed toe-off "
                        "states per gait, core.state.replan_step each, in-process (--markdown: its section)")
    b.add_argument("--node-library-dir", default="default", help="the library of --node-library (default: shipped)")
    b.add_argument("--profile", choices=PROFILES, default=None,
                   help="the --node-library requests' profile (default: planner.yaml's default)")
    b.set_defaults(func=cmd_bench)
    fe = sub.add_parser("feasibility", help="map a speed x step-length grid: converged, verified, mesh, time")
    fe.add_argument("--out", default="docs", help="writes feasibility.md, feasibility.json, figures/feasibility.png")
    fe.add_argument("--gait", action="append", choices=("two_phase", "three_phase"))
    fe.add_argument("--step-lengths", type=float, nargs="+", default=None, help="m (default: 8 from 0.15 to 0.65)")
    fe.add_argument("--speeds", type=float, nargs="+", default=None, help="m/s (default: 8 from 0.1 to 1.3)")
    fe.add_argument("--workers", type=int, default=2, help="planning processes")
    fe.add_argument("--max-time", type=float, default=40.0, help="IPOPT time limit per grid point (s)")
    fe.add_argument("--merge", default=None, help="feasibility.json of an earlier run: keep its other gaits")
    fe.set_defaults(func=lambda a: __import__("biped_planner.analysis.feasibility",
                                              fromlist=["main_feasibility"]).main_feasibility(a))
    from .bench import add_library_arguments
    from .library_cli import add_library_commands

    add_library_commands(sub)
    add_library_arguments(sub.choices["bench"])
