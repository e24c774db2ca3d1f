"""`biped-planner library build | info | audit`: build a gait library on the pool, describe one, or probe the
reachable region between its rows."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.config import PROFILES, load_planner, load_robot
from ..core.gaits import GAIT_TYPES
from ..core.library.build import build_library
from ..core.library.lookup import GaitLibrary
from ..core.library.maintain import add_sensitivities, merge_entries
from ..core.library.pieces import ALL_PIECE_KINDS, PIECE_KINDS, build_pieces
from ..core.library.store import (
    DEFAULT_SPACING,
    MANIFEST,
    POINTS_DIR,
    LibraryError,
    LibraryGrid,
    config_hash,
    geometric_values,
)
from ..core.pool import PlannerSpec, progress_bar, shutdown
from .region_audit import DEFAULT_FRACTIONS


def grid_from_args(args: argparse.Namespace) -> LibraryGrid:
    """The grid of the command line: explicit values, else geometric over the reachable box."""
    params = load_planner()
    gaits, profiles = tuple(args.gait or GAIT_TYPES), tuple(args.profile or PROFILES)
    speeds = tuple(args.speeds) if args.speeds else geometric_values(*params.reachable_speed_m_s, args.spacing)
    steps = (tuple(args.step_lengths) if args.step_lengths
             else geometric_values(*params.reachable_step_length_m, args.spacing))
    return LibraryGrid(speeds, steps, gaits, profiles)


def cmd_build(args: argparse.Namespace) -> int:
    grid = grid_from_args(args)
    spec = PlannerSpec(ipopt_options={"ipopt.max_wall_time": args.max_time})
    print(f"{len(grid.points(load_planner()))} grid points ({len(grid.speeds_m_s)} speeds x "
          f"{len(grid.step_lengths_m)} step lengths x {len(grid.gaits)} gaits x {len(grid.profiles)} profiles, "
          "reachable ones) -> " + args.out, file=sys.stderr)
    summary = _pool_run(lambda: build_library(args.out, grid, spec=spec, workers=args.workers, address=args.address,
                                              neighbour_passes=args.neighbour_passes,
                                              multipliers=not args.no_sensitivities,
                                              progress=lambda label: progress_bar(label + " ")))
    if summary is None:
        return 2
    print(summary.line())
    return 0 if summary.verified else 1


def _pool_run(job: Callable[[], Any]) -> Any:
    """A build on the pool: its summary, or None after printing a LibraryError; Ray shut down after."""
    try:
        return job()
    except LibraryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    finally:
        shutdown()


def cmd_pieces(args: argparse.Namespace) -> int:
    """Solve and store the walk pieces (initiations, terminations) of a library's entries."""
    spec = PlannerSpec(ipopt_options={"ipopt.max_wall_time": args.max_time})
    summary = _pool_run(lambda: build_pieces(
        GaitLibrary.load(args.path), spec=spec, workers=args.workers, address=args.address,
        profiles=tuple(args.profile) if args.profile else None, gaits=tuple(args.gait) if args.gait else None,
        kinds=tuple(args.kind) if args.kind else PIECE_KINDS, box=tuple(args.box) if args.box else None,
        progress=progress_bar("walk pieces ")))
    if summary is None:
        return 2
    print(summary.line())
    return 0 if summary.verified == summary.total else 1


def _in_place(job: Callable[..., Any], args: argparse.Namespace, label: str) -> Any:
    """A library folder's in-place pool job (sensitivities, remesh) on --workers / --address, Ray shut down after."""
    try:
        return job(args.path, workers=args.workers, address=args.address, progress=progress_bar(label))
    finally:
        shutdown()


def _in_place_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="?", default="library")
    parser.add_argument("--workers", type=int, default=1, help="Ray actors (1: this process, no Ray)")
    parser.add_argument("--address", default=None, help="an existing Ray cluster ('auto' or host:port)")


def cmd_sensitivities(args: argparse.Namespace) -> int:
    done, missing, wall = _in_place(add_sensitivities, args, "sensitivities ")
    print(f"{args.path}: {done} entries given multipliers and sensitivities in {wall:.0f} s; "
          f"{missing} verified entries without them (their self re-solve failed: plain library starts)")
    return 0 if missing == 0 else 1


def cmd_refresh(args: argparse.Namespace) -> int:
    from ..core.library.maintain import refresh_entries, refresh_pieces

    solved, refused, wall = _in_place(refresh_entries, args, "entries ")
    print(f"{args.path}: {solved} entries re-solved under today's gate, {refused} refused, in {wall:.0f} s")
    p_solved, p_refused, p_wall = _in_place(refresh_pieces, args, "pieces ")
    print(f"{args.path}: {p_solved} walk pieces planned again, {p_refused} refused, in {p_wall:.0f} s")
    return 0 if refused + p_refused == 0 else 1


def cmd_remesh(args: argparse.Namespace) -> int:
    from ..core.library.maintain import remesh_entries

    moved, kept, wall = _in_place(remesh_entries, args, "one mesh ")
    print(f"{args.path}: {moved} entries moved onto their common mesh in {wall:.0f} s; {kept} keep their own "
          "(finer, or refused by the gate there)")
    return 0


def cmd_merge(args: argparse.Namespace) -> int:
    try:
        added = merge_entries(args.into, args.sources, farther_than=args.farther_than, region_ends=args.region_ends)
    except LibraryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for key in added:
        print(f"added {key}")
    print(f"{args.into}: {len(added)} entries added from {len(args.sources)} folder(s); "
          f"next: biped-planner library remesh {args.into}, then library sensitivities {args.into}")
    return 0


def verified_regions(manifest: dict) -> dict[str, dict[str, list[list[float]]]]:
    """Per profile and gait, the region its verified entries span, in planner.yaml's row format [step length,
    slowest, fastest speed] (per step length of the grid, the longest contiguous run of verified speeds): what
    reachable.region_by_profile holds for a profile that reaches less than reachable.region."""
    from types import SimpleNamespace

    from .feasibility import region_columns

    grid = manifest["grid"]
    on_grid = [r for r in manifest["entries"]  # merged entries (library merge) are off the grid: starts only
               if r["request"]["step_length_m"] in grid["step_lengths_m"] and r["request"]["speed_m_s"] in
               grid["speeds_m_s"]]
    points = [SimpleNamespace(gait=(r["request"]["gait_type"], r["request"]["profile"]),
                              step_length_m=r["request"]["step_length_m"], speed_m_s=r["request"]["speed_m_s"],
                              verified=r["status"] == "verified") for r in on_grid]
    out: dict[str, dict[str, list[list[float]]]] = {}
    for gait, profile in sorted({p.gait for p in points}):
        out.setdefault(profile, {})[gait] = region_columns(points, (gait, profile))
    return out


def profile_region_rows(manifest: dict, params, profile: str) -> dict[str, list[list[float]]]:
    """planner.yaml reachable.region_by_profile rows for a profile, from a library holding it and the paper
    profile: per grid step length, the profile's verified run of speeds, widened to reachable.region's span at
    that step length on each side where it verified every grid point the paper profile did."""
    from ..core.request import region_speed_span

    regions = verified_regions(manifest)
    out = {}
    for gait, rows in regions.get(profile, {}).items():
        paper = {row[0]: row for row in regions.get("paper", {}).get(gait, [])}
        mine = []
        for step, lo, hi in rows:
            span = region_speed_span(params, gait, step, "paper")
            ref = paper.get(step)
            if span and ref:
                lo = round(span[0], 4) if lo == ref[1] else lo
                hi = round(span[1], 4) if hi == ref[2] else hi
            mine.append([step, lo, hi])
        out[gait] = mine
    return out


def cmd_info(args: argparse.Namespace) -> int:
    path = Path(args.path)
    try:
        manifest = json.loads((path / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        print(f"error: {path}: no readable gait library ({exc})", file=sys.stderr)
        return 2
    grid = LibraryGrid.from_json(manifest["grid"])
    current = config_hash(load_robot(), load_planner(), tuple(grid.profiles))
    rows = manifest["entries"]

    def count(gait: str, profile: str, verified_only: bool) -> int:
        return sum(r["request"]["gait_type"] == gait and r["request"]["profile"] == profile
                   and (r["status"] == "verified" or not verified_only) for r in rows)

    info = {"path": str(path), "format_version": manifest["format_version"], "config_hash": manifest["config_hash"],
            "matches_this_config": manifest["config_hash"] == current,
            "grid": {"speeds_m_s": [grid.speeds_m_s[0], grid.speeds_m_s[-1], len(grid.speeds_m_s)],
                     "step_lengths_m": [grid.step_lengths_m[0], grid.step_lengths_m[-1], len(grid.step_lengths_m)],
                     "gaits": grid.gaits, "profiles": grid.profiles},
            "verified": {f"{g}/{p}": f"{count(g, p, True)}/{count(g, p, False)}" for g in grid.gaits
                         for p in grid.profiles},
            "size_bytes": sum(f.stat().st_size for f in path.rglob("*") if f.is_file()),
            "summary": manifest.get("summary"), "verified_regions": verified_regions(manifest),
            "region_by_profile": {p: profile_region_rows(manifest, load_planner(), p)
                                  for p in grid.profiles if p != "paper"}}
    if info["matches_this_config"]:
        info["loadable_entries"] = len(GaitLibrary.load(path))
    print(json.dumps(info, indent=1))
    return 0


def cmd_audit(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from ..core.library.lookup import load_library
    from .region_audit import audit_jobs, run_audit, summary_lines

    params = load_planner()
    profile = args.profile or params.default_profile
    loaded = load_library(args.library, load_robot(), params)
    if loaded.refused:  # the audit would measure the cold path, not the node's
        print(f"error: {loaded.message}", file=sys.stderr)
        return 2
    jobs = [j for g in (args.gait or GAIT_TYPES)
            for j in audit_jobs(params, g, profile, tuple(args.fractions), args.library)]
    print(f"{len(jobs)} points half-way between the {profile} region's rows -> planned as the node plans them",
          file=sys.stderr)
    try:
        max_time_s = params.solver.max_wall_time_s if args.max_time is None else args.max_time
        points = run_audit(jobs, workers=args.workers, address=args.address, max_time_s=max_time_s,
                           progress=progress_bar("audit "), library=loaded.library)
    finally:
        shutdown()
    if args.json:
        Path(args.json).write_text(json.dumps([{**asdict(p), "planned": p.planned} for p in points], indent=1))
    print("\n".join(summary_lines(points)))
    return 0 if all(p.planned for p in points) else 1


def map_grid(args: argparse.Namespace) -> LibraryGrid:
    """The continuation map's grid: n values evenly spaced (linear) over each range, as the feasibility map, plus
    the extra values outside it (a wider box around the same grid: the shared points keep their files)."""
    import numpy as np

    params = load_planner()
    speeds = tuple(sorted({*(float(v) for v in np.round(np.linspace(*args.speed_range, args.n_speeds), 4)),
                           *(round(float(v), 4) for v in args.extra_speeds)}))
    steps = tuple(sorted({*(float(v) for v in np.round(np.linspace(*args.step_range, args.n_steps), 4)),
                          *(round(float(v), 4) for v in args.extra_steps)}))
    return LibraryGrid(speeds, steps, tuple(args.gait or GAIT_TYPES), (args.profile or params.default_profile,))


def cmd_map(args: argparse.Namespace) -> int:
    import time

    from ..core.library.continuation_map import run_map
    from ..core.library.lookup import load_library

    grid = map_grid(args)
    if not args.render_only:
        loaded = load_library(args.library, load_robot(), load_planner())
        if loaded.refused:
            print(f"error: {loaded.message}", file=sys.stderr)
            return 2
        spec = PlannerSpec(ipopt_options={"ipopt.max_wall_time": args.max_time})
        t0 = time.perf_counter()
        print(f"continuation map: {len(grid.speeds_m_s)} x {len(grid.step_lengths_m)} x {len(grid.gaits)} gaits, "
              f"profile {grid.profiles[0]} -> {args.out}", file=sys.stderr, flush=True)
        if args.carry_refused:
            from .feasibility import carried_refusals

            folder = Path(args.out) / POINTS_DIR
            folder.mkdir(parents=True, exist_ok=True)
            carried = [e for e in carried_refusals(Path(args.carry_refused), grid, load_planner())
                       if not (folder / f"{e.key}.npz").is_file()]
            for entry in carried:
                entry.write(folder)
            print(f"{len(carried)} refused points carried from {args.carry_refused}", file=sys.stderr, flush=True)
        retry = None
        if args.retry_refused:
            from .feasibility import retry_points

            retry = retry_points(Path(args.retry_refused), grid, args.retry_all_weights)
            weights = load_planner().fallback_weights
            print(f"retrying {len(retry)} refused points of {args.retry_refused} at objective weights "
                  f"{(['default'] if args.retry_all_weights else []) + list(weights)}", file=sys.stderr, flush=True)
        try:
            summary = run_map(args.out, grid, library=None if args.cold_seeds else loaded.library, spec=spec,
                              workers=args.workers, address=args.address, max_path_s=args.max_path_time,
                              cold_seeds=args.cold_seeds, far=args.far, retry=retry,
                              seed_profiles=tuple(args.seed_profile or ()), log=lambda s: print(
                                  f"[{time.perf_counter() - t0:7.0f} s] {s}", file=sys.stderr, flush=True))
        finally:
            shutdown()
        print(summary.line())
        if args.edges:
            from ..core.library.continuation_map import run_edges

            try:
                solved = run_edges(args.out, grid, spec=spec, workers=args.workers, address=args.address,
                                   max_path_s=args.max_path_time, sides=tuple(args.edges), log=lambda s: print(
                                       f"[{time.perf_counter() - t0:7.0f} s] {s}", file=sys.stderr, flush=True))
            finally:
                shutdown()
            print(f"{solved} edge probes solved ({time.perf_counter() - t0:.0f} s in all)")
    if args.doc:
        from .feasibility import update_planner_yaml, write_continuation_docs

        earlier = Path(args.earlier) if args.earlier else None
        inner = (tuple(args.step_range), tuple(args.speed_range)) if args.extra_speeds or args.extra_steps else None
        reachable = write_continuation_docs(Path(args.out), grid, Path(args.doc), args.command or _command_line(),
                                            earlier, inner)
        if args.planner_yaml:
            update_planner_yaml(Path(args.planner_yaml), reachable)
        print(json.dumps(reachable))
    return 0


def _command_line() -> str:
    return "biped-planner " + " ".join(sys.argv[1:])


def add_library_commands(sub: argparse._SubParsersAction) -> None:
    """`library build` and `library info`."""
    lib = sub.add_parser("library", help="gait library: build (solve, verify, store a grid) or info")
    lsub = lib.add_subparsers(dest="library_command", required=True)
    b = lsub.add_parser("build", help="solve and store every reachable grid point not stored yet (resumable)")
    b.add_argument("--out", default="library", help="library folder (created; resumed when it exists)")
    b.add_argument("--gait", action="append", choices=GAIT_TYPES)
    b.add_argument("--profile", action="append", choices=PROFILES, help="default: every profile")
    b.add_argument("--spacing", type=float, default=DEFAULT_SPACING,
                   help="relative grid spacing over the reachable box (0.04: every request within ~2 %%)")
    b.add_argument("--speeds", type=float, nargs="+", default=None, help="explicit speeds (m/s)")
    b.add_argument("--step-lengths", type=float, nargs="+", default=None, help="explicit step lengths (m)")
    b.add_argument("--workers", type=int, default=None, help="Ray actors (default: all CPUs; 1: this process, no Ray)")
    b.add_argument("--address", default=None, help="an existing Ray cluster ('auto' or host:port)")
    b.add_argument("--neighbour-passes", type=int, default=1,
                   help="re-solve points from their neighbours' optima, keep the lowest (0: none)")
    b.add_argument("--no-sensitivities", action="store_true",
                   help="store neither multipliers nor sensitivities (no predictor starts; ~1/4 the size)")
    b.add_argument("--max-time", type=float, default=60.0, help="IPOPT wall-time limit per plan (s)")
    b.set_defaults(func=cmd_build)
    i = lsub.add_parser("info", help="describe a library folder: grid, points verified, size, config match")
    i.add_argument("path", nargs="?", default="library")
    i.set_defaults(func=cmd_info)
    sens = lsub.add_parser("sensitivities", help="give every verified entry of a library its multipliers and "
                                                 "parametric sensitivities (in place, resumable; format 2)")
    _in_place_arguments(sens)
    sens.set_defaults(func=cmd_sensitivities)
    mg = lsub.add_parser("merge", help="add the verified plans of other library folders (e.g. `library map` "
                                       "folders) at the library's weight that it does not hold; then run "
                                       "`library sensitivities`")
    mg.add_argument("sources", nargs="+", help="library folders built for the same config")
    mg.add_argument("--into", default="library", help="the library folder to add to")
    mg.add_argument("--farther-than", type=float, default=None, metavar="STEPS",
                    help="only plans more than STEPS library grid steps from every entry of their gait and profile "
                         "held so far (a map's new reach, not its density)")
    mg.add_argument("--region-ends", action="store_true",
                    help="with --farther-than: add the plans at either end of a planner.yaml region row all the same")
    mg.set_defaults(func=cmd_merge)
    pc = lsub.add_parser("pieces", help="solve and store each entry's walk initiation and termination (resumable): "
                                        "a walk of library gaits is then assembled without a solve")
    _in_place_arguments(pc)
    pc.add_argument("--gait", action="append", choices=GAIT_TYPES)
    pc.add_argument("--profile", action="append", choices=PROFILES, help="default: every profile")
    pc.add_argument("--kind", action="append", choices=ALL_PIECE_KINDS,
                    help="default: initiation and termination; transition: between entries one grid step apart "
                         "(and each to itself)")
    pc.add_argument("--box", type=float, nargs=4, metavar=("VMIN", "VMAX", "LMIN", "LMAX"), default=None,
                    help="only entries with speed (m/s) and step length (m) in this box")
    pc.add_argument("--max-time", type=float, default=120.0, help="IPOPT wall-time limit per piece (s)")
    pc.set_defaults(func=cmd_pieces)
    rf = lsub.add_parser("refresh", help="judge every verified entry and walk piece by today's gate (after a change "
                                         "of the NLP or the gate); re-solve from itself each one that fails, then "
                                         "the pieces that no longer meet their entries")
    _in_place_arguments(rf)
    rf.set_defaults(func=cmd_refresh)
    rm = lsub.add_parser("remesh", help="move every verified entry (merged ones too) onto its gait and profile's "
                                        "common mesh where it passes the gate there (a start from it builds no NLP)")
    _in_place_arguments(rm)
    rm.set_defaults(func=cmd_remesh)
    a = lsub.add_parser("audit", help="plan points between the reachable region's rows as the node does; list "
                                      "those inside the region that get no plan (exit status 1 if any)")
    a.add_argument("--profile", choices=PROFILES, default=None, help="default: planner.yaml's default profile")
    a.add_argument("--gait", action="append", choices=GAIT_TYPES)
    a.add_argument("--fractions", type=float, nargs="+", default=list(DEFAULT_FRACTIONS),
                   help="where in each interpolated speed span to probe (0 slowest, 1 fastest)")
    a.add_argument("--library", default="default", help="'default' (the shipped one), 'none' (cold), or a folder")
    a.add_argument("--workers", type=int, default=None, help="Ray actors (default: all CPUs; 1: this process, no Ray)")
    a.add_argument("--address", default=None, help="an existing Ray cluster ('auto' or host:port)")
    a.add_argument("--max-time", type=float, default=None,
                   help="IPOPT wall-time limit per solve (s; default: the node's, planner.yaml solver.max_wall_time_s)")
    a.add_argument("--json", default=None, help="write every probe's outcome to this file")
    a.set_defaults(func=cmd_audit)
    m = lsub.add_parser("map", help="the continuation map: every point of a speed x step-length grid planned by "
                                    "continuation from its verified neighbours until nothing changes (resumable; "
                                    "the folder is a gait library); --doc renders docs/feasibility.md from it")
    m.add_argument("--out", default="map", help="map folder (created; resumed when it exists)")
    m.add_argument("--gait", action="append", choices=GAIT_TYPES)
    m.add_argument("--profile", choices=PROFILES, default=None, help="default: planner.yaml's default profile")
    m.add_argument("--step-range", type=float, nargs=2, default=[0.15, 0.65], help="m")
    m.add_argument("--n-steps", type=int, default=10, help="step lengths, linear over --step-range")
    m.add_argument("--speed-range", type=float, nargs=2, default=[0.1, 1.3], help="m/s")
    m.add_argument("--n-speeds", type=int, default=10, help="speeds, linear over --speed-range")
    m.add_argument("--extra-speeds", type=float, nargs="*", default=(), metavar="M_S",
                   help="speeds added to the grid outside --speed-range (a wider box; e.g. 0.05 1.5)")
    m.add_argument("--extra-steps", type=float, nargs="*", default=(), metavar="M",
                   help="step lengths added to the grid outside --step-range (e.g. 0.1 0.7)")
    m.add_argument("--library", default="default",
                   help="seeds: points within one grid step of its entries start from them ('none': cold seeds)")
    m.add_argument("--cold-seeds", action="store_true", help="seed every point cold (default guess) instead")
    m.add_argument("--seed-profile", action="append", choices=PROFILES,
                   help="seed from the library entries of this profile (repeat: the first near enough wins; "
                        "default: the map's own profile). A robust plan is a feasible start for the paper profile")
    m.add_argument("--workers", type=int, default=None, help="Ray actors (default: all CPUs; 1: this process, no Ray)")
    m.add_argument("--address", default=None, help="an existing Ray cluster ('auto' or host:port)")
    m.add_argument("--max-time", type=float, default=40.0, help="IPOPT wall-time limit per plan (s)")
    m.add_argument("--max-path-time", type=float, default=90.0, help="time limit of one continuation path (s)")
    m.add_argument("--far", action="store_true",
                   help="then try each refused point no verified grid neighbour reaches once from the nearest "
                        "verified point (diagonals, points only tried cold), and continue the rounds from it")
    m.add_argument("--retry-refused", default=None, metavar="FEASIBILITY_JSON",
                   help="map only the points this earlier render refused, at planner.yaml objective.fallback_weights, "
                        "from the points verified there (render with --earlier the same file)")
    m.add_argument("--carry-refused", default=None, metavar="FEASIBILITY_JSON",
                   help="first store the grid points this earlier render refused as refused (its binding), tried "
                        "from the neighbours it verified: re-solved only from neighbours that verify in this run "
                        "(a wider box around an earlier map; render with --earlier the same file)")
    m.add_argument("--retry-all-weights", action="store_true",
                   help="with --retry-refused: the default weight too (after a change of the planner), joint-limit "
                        "refusals first, then fastest first")
    m.add_argument("--edges", nargs="*", choices=("low", "high"), default=(),
                   help="then probe each row's slowest / fastest verified speed 15 %% further (up to 2 probes)")
    m.add_argument("--doc", default=None, help="write feasibility.md / .json / figures there from the map")
    m.add_argument("--render-only", action="store_true", help="no solving: only --doc from what is stored")
    m.add_argument("--planner-yaml", default=None,
                   help="with --doc: rewrite this planner.yaml's reachable section from the map (its profile's rows, "
                        "the box, the refused points with their binding constraint)")
    m.add_argument("--command", default=None, help="with --doc: the command line to cite (default: this one)")
    m.add_argument("--earlier", default=None, metavar="FEASIBILITY_JSON",
                   help="with --doc: the points the map folder does not hold are taken from this earlier render "
                        "(e.g. after re-running one column into its own folder)")
    m.set_defaults(func=cmd_map)
