"""The gait library's stored format: the grid, its entries (one point file each), the manifest and the config hash.

Layout of a library folder (format version 2):
    manifest.json         format_version, config_hash, grid, defaults, common_counts, one index row per point, summary
    points/<key>.npz      one file per grid point, written atomically: meta (JSON), raw_solution,
                          mesh_<phase index> (interval fractions), lam_x / lam_g, and sens_x / sens_lam_g /
                          sens_lam_x (d/d(speed, step length), float32; `library sensitivities` adds them to a
                          library that lacks them)
    walk_pieces.json      stored walk pieces (core.library.pieces): format_version, config_hash (the library's),
                          walk_hash (the walk settings the pieces' NLPs depend on, PIECE_WALK_SETTINGS), a row each
    walk_pieces/<key>.npz one file per piece, the point-file format (key <entry key>-<kind>)
Sizes and the shipped library: docs/library.md.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import PAPER_PROFILE, PlannerParams, ProfileParams, RobotParams
from ..errors import PlannerError
from ..gaits import GAIT_TYPES
from ..request import PlanRequest, validate_request
from ..sensitivity import PrimalDual, Sensitivity, SensitivityError
from ..transcription import Mesh

if TYPE_CHECKING:
    from ..planner import Planner
    from ..solution import GaitPlan

FORMAT_VERSION = 2  # 2: multipliers and sensitivities in every verified entry
MANIFEST = "manifest.json"
POINTS_DIR = "points"
DEFAULT_SPACING = 0.04  # relative grid spacing: every request within ~2 % of an entry (issue 12)
# Parameters that do not change the NLP of a stored mesh (how a plan is found, which requests are accepted, and
# the gate's thresholds: every entry is gated again when it is restored, by today's gate, as code changes to the
# gate are): a library survives their edits. Everything else is in the config hash.
UNHASHED_PARAMS = ("verification", "reachable_step_length_m", "reachable_speed_m_s", "reachable_step_period_s",
                   "reachable_clearance_height_m", "reachable_region", "reachable_profile_regions",
                   "paper_step_length_m", "paper_speed_m_s", "intervals_per_phase", "mesh", "solver",
                   "default_profile", "profiles", "walk", "reachable_refused", "fallback_weights")
SAME_VALUE_REL = 1e-9  # a request is "on" a grid point when speed and step length agree to this


def default_library_dir() -> Path | None:
    """The library shipped with the package (source tree `library/`, or share/biped_planner/library), if any."""
    import sys

    here = Path(__file__).resolve().parent
    for candidate in (here.parents[2] / "library", Path(sys.prefix) / "share" / "biped_planner" / "library"):
        if (candidate / MANIFEST).is_file():
            return candidate
    return None


class LibraryError(Exception):
    """A library folder that cannot be used: missing, another format version, other parameters."""


def library_path(setting: str) -> Path | None:
    """A library_dir setting (the node's parameter, the CLI's --library): "default" the shipped library, "" or
    "none" no library, else a folder."""
    if setting.strip().lower() in ("", "none"):
        return None
    return default_library_dir() if setting == "default" else Path(setting).expanduser()


def config_hash(robot: RobotParams, params: PlannerParams, profiles: tuple[str, ...] = (PAPER_PROFILE,)) -> str:
    """SHA-256 (first 16 hex digits) of every robot.yaml / planner.yaml value that shapes a solution of these
    profiles. A profile's constraints count only when it adds some (the paper profile adds none), so adding a
    profile to planner.yaml leaves the libraries of the others valid."""
    planner_values = {k: v for k, v in asdict(params).items() if k not in UNHASHED_PARAMS}
    added = {name: asdict(params.profile(name)) for name in sorted(profiles)
             if name in params.profile_names and params.profile(name) != ProfileParams()}
    if added:
        planner_values["profile_constraints"] = added
    text = json.dumps({"robot": asdict(robot), "planner": planner_values}, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def geometric_values(lo: float, hi: float, spacing: float) -> tuple[float, ...]:
    """Values from lo to hi, evenly spaced in log, consecutive ratios at most 1 + spacing."""
    n = max(1, math.ceil(math.log(hi / lo) / math.log1p(spacing) - 1e-9)) if hi > lo else 0
    return tuple(float(v) for v in np.round(np.geomspace(lo, hi, n + 1), 6))


@dataclass(frozen=True)
class GridPoint:
    """One grid point of one gait and profile."""

    gait: str
    profile: str
    speed_m_s: float
    step_length_m: float

    @property
    def key(self) -> str:
        """File name stem: values, not indices, so a refined grid reuses the points it shares."""
        return f"{self.gait}-{self.profile}-v{self.speed_m_s:.6f}-L{self.step_length_m:.6f}"

    def request(self) -> PlanRequest:
        return PlanRequest(self.gait, self.speed_m_s, self.step_length_m, profile=self.profile)


@dataclass(frozen=True)
class LibraryGrid:
    """Speeds x step lengths per gait and profile; points outside the reachable region are left out."""

    speeds_m_s: tuple[float, ...]
    step_lengths_m: tuple[float, ...]
    gaits: tuple[str, ...] = GAIT_TYPES
    profiles: tuple[str, ...] = ("paper",)

    @staticmethod
    def spaced(params: PlannerParams, spacing: float = DEFAULT_SPACING, gaits: tuple[str, ...] = GAIT_TYPES,
               profiles: tuple[str, ...] = ("paper",)) -> LibraryGrid:
        """A geometric grid over the configured reachable box, `spacing` apart (relative) on both axes."""
        return LibraryGrid(geometric_values(*params.reachable_speed_m_s, spacing),
                           geometric_values(*params.reachable_step_length_m, spacing), tuple(gaits), tuple(profiles))

    def points(self, params: PlannerParams) -> list[GridPoint]:
        """The grid points inside the reachable box, step-period range and measured region of each gait."""
        out = []
        for gait in self.gaits:
            for profile in self.profiles:
                for step in self.step_lengths_m:
                    for speed in self.speeds_m_s:
                        point = GridPoint(gait, profile, speed, step)
                        try:
                            validate_request(point.request(), params)
                        except PlannerError:
                            continue
                        out.append(point)
        return out

    def neighbours(self, point: GridPoint) -> list[GridPoint]:
        """The grid points one step away in speed or step length (same gait and profile)."""
        i, j = self.speeds_m_s.index(point.speed_m_s), self.step_lengths_m.index(point.step_length_m)
        out = []
        for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            if 0 <= i + di < len(self.speeds_m_s) and 0 <= j + dj < len(self.step_lengths_m):
                out.append(replace(point, speed_m_s=self.speeds_m_s[i + di], step_length_m=self.step_lengths_m[j + dj]))
        return out

    def log_steps(self) -> tuple[float, float]:
        """Mean log-ratio between neighbouring speeds and step lengths (the distance unit of nearest())."""
        def step(values: tuple[float, ...]) -> float:
            if len(values) < 2:
                return math.log1p(DEFAULT_SPACING)
            return math.log(values[-1] / values[0]) / (len(values) - 1)

        return step(self.speeds_m_s), step(self.step_lengths_m)

    def to_json(self) -> dict:
        return {k: list(v) for k, v in asdict(self).items()}

    @staticmethod
    def from_json(d: dict) -> LibraryGrid:
        return LibraryGrid(**{k: tuple(v) for k, v in d.items()})


@dataclass
class LibraryEntry:
    """One grid point's outcome: a verified plan's data, or why there is none."""

    key: str
    request: PlanRequest  # validated: weight, clearance and profile filled in
    status: str  # "verified" or a PlannerError code
    objective: float | None = None
    source: str = "cold"  # how the stored optimum was found: "cold" or "from <neighbour key>"
    neighbour_pass: int = 0  # neighbour passes done for this point
    found_in_pass: int = 0  # the pass that found the stored optimum (0: the cold solve)
    solve_time_s: float = 0.0  # wall time of every solve of this point, all stages
    iterations: int = 0  # of the stored plan's solve
    counts: tuple[int, ...] = ()
    message: str = ""
    own_mesh_reason: str = ""  # why it is not on its gait's common mesh (needs finer, or that re-solve failed)
    tried: tuple[str, ...] = ()  # continuation map: the neighbour keys this point was continued from
    binding: str = ""  # continuation map: the constraint that binds where the point stays refused
    metrics: dict[str, float] = field(default_factory=dict)  # the plan's metrics (what the gate's pass computes)
    bound_backoff: dict[str, float] = field(default_factory=dict)  # the NLP rows its solve tightened (GaitPlan's)
    mesh: Mesh | None = field(default=None, repr=False)
    raw_solution: np.ndarray | None = field(default=None, repr=False)
    raw_multipliers: dict[str, np.ndarray] | None = field(default=None, repr=False)
    sensitivity: Sensitivity | None = field(default=None, repr=False)
    path: Path | None = field(default=None, repr=False)  # its point file (arrays loaded on first use)

    @property
    def verified(self) -> bool:
        return self.status == "verified"

    def meta(self) -> dict:
        """The JSON-able part (manifest row and the point file's meta)."""
        return {"key": self.key, "request": asdict(self.request), "status": self.status, "objective": self.objective,
                "source": self.source, "neighbour_pass": self.neighbour_pass, "found_in_pass": self.found_in_pass,
                "solve_time_s": self.solve_time_s,
                "iterations": self.iterations, "counts": list(self.counts), "message": self.message,
                "own_mesh_reason": self.own_mesh_reason, "metrics": self.metrics, "tried": list(self.tried),
                "binding": self.binding, **({"bound_backoff": self.bound_backoff} if self.bound_backoff else {})}

    @staticmethod
    def from_meta(meta: dict, path: Path | None = None) -> LibraryEntry:
        return LibraryEntry(**{**meta, "request": PlanRequest(**meta["request"]), "counts": tuple(meta["counts"]),
                               "tried": tuple(meta.get("tried", ())), "path": path})

    def load_arrays(self) -> LibraryEntry:
        """Read the solution, mesh and multipliers from the point file (once)."""
        if self.raw_solution is None and self.verified and self.path is not None:
            with np.load(self.path) as z:
                self.raw_solution = z["raw_solution"]
                self.mesh = Mesh(tuple(z[f"mesh_{i}"] for i in range(len(self.counts))))
                self.raw_multipliers = {k: z[k] for k in ("lam_x", "lam_g") if k in z} or None
                self.sensitivity = Sensitivity.from_arrays(z)
        return self

    def primal_dual(self) -> PrimalDual | None:
        """The stored optimum with its multipliers (None when they are not stored)."""
        self.load_arrays()
        if not self.raw_multipliers or "lam_g" not in self.raw_multipliers:
            return None
        return PrimalDual(self.raw_solution, self.raw_multipliers["lam_g"], self.raw_multipliers["lam_x"])

    def write(self, folder: Path) -> Path:
        """Write the point file atomically (temporary file, fsync, rename)."""
        arrays: dict[str, Any] = {"meta": np.array(json.dumps(self.meta()))}
        if self.verified:
            arrays["raw_solution"] = self.raw_solution
            arrays.update({f"mesh_{i}": f for i, f in enumerate(self.mesh.fractions)})
            arrays.update(self.raw_multipliers or {})
            arrays.update(self.sensitivity.arrays() if self.sensitivity is not None else {})
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        path = folder / f"{self.key}.npz"
        tmp = folder / f".{self.key}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        self.path = path
        return path

    @staticmethod
    def read(path: Path) -> LibraryEntry:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
        return LibraryEntry.from_meta(meta, path)


def entry_from_plan(point: GridPoint, plan: GaitPlan, source: str, solve_time_s: float, multipliers: bool,
                    planner: Planner | None = None) -> LibraryEntry:
    """An entry of a verified plan; with multipliers (and a planner) also its sensitivities."""
    sensitivity = None
    if multipliers and planner is not None:
        try:
            sensitivity = planner.sensitivity(plan)
        except SensitivityError:
            pass  # a singular KKT matrix: this entry is a plain library start
    return LibraryEntry(key=point.key, request=plan.request, status="verified", objective=float(plan.solver.objective),
                        source=source, solve_time_s=solve_time_s, iterations=plan.solver.iterations,
                        counts=tuple(plan.intervals_per_phase), mesh=plan.mesh, raw_solution=plan.raw_solution,
                        metrics={k: float(v) for k, v in plan.metrics.items() if isinstance(v, (int, float))},
                        raw_multipliers=dict(plan.raw_multipliers) if multipliers else None, sensitivity=sensitivity,
                        bound_backoff=dict(plan.bound_backoff))


def restore_entry(planner: Planner, entry: LibraryEntry) -> GaitPlan:
    """An entry as a GaitPlan (one gate check, no solve)."""
    entry.load_arrays()
    return planner.restore(entry.request, entry.mesh, entry.raw_solution, entry.objective, entry.raw_multipliers,
                           metrics=entry.metrics, bound_backoff=entry.bound_backoff)



def mesh_key(gait: str, profile: str) -> str:
    """The key of a gait and profile's common mesh in manifest.json's common_counts."""
    return f"{gait}/{profile}"


def mesh_of(common: dict[str, tuple[int, ...]], gait: str, profile: str) -> tuple[int, ...] | None:
    """A gait and profile's common mesh; a key of the gait alone (libraries of round 4) serves every profile."""
    return common.get(mesh_key(gait, profile)) or common.get(gait)




def stored_common_counts(path: Path) -> dict[str, tuple[int, ...]]:
    """The common meshes an earlier build of this folder chose (kept, so a resumed build does not churn)."""
    try:
        stored = json.loads((path / MANIFEST).read_text()).get("common_counts") or {}
    except (OSError, ValueError):
        return {}
    return {g: tuple(c) for g, c in stored.items()}


def replace_manifest(path: Path, manifest: dict, name: str = MANIFEST) -> None:
    """Write a library folder's manifest (or another index file in it) atomically (a temporary file renamed over
    it)."""
    tmp = path / f".{name}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, path / name)


def write_manifest(path: Path, grid: LibraryGrid, digest: str, params: PlannerParams,
                    entries: dict[str, LibraryEntry], summary: dict | None = None,
                    common: dict[str, tuple[int, ...]] | None = None) -> None:
    old = json.loads((path / MANIFEST).read_text()) if (path / MANIFEST).is_file() else {}
    manifest = {"format_version": FORMAT_VERSION, "config_hash": digest, "grid": grid.to_json(),
                "defaults": {"weight": params.weight, "clearance_height_m": params.clearance_height_m,
                             "intervals_per_phase": params.intervals_per_phase},
                "common_counts": {g: list(c) for g, c in (common or {}).items()} or old.get("common_counts", {}),
                "entries": [{**e.meta(), "file": f"{POINTS_DIR}/{e.key}.npz"} for e in entries.values()]
                or old.get("entries", []),
                "summary": summary or old.get("summary")}
    replace_manifest(path, manifest)



def grid_distance(logs: np.ndarray, unit: np.ndarray, request: PlanRequest) -> np.ndarray:
    """Distances in library grid steps from rows of (log speed, log step length) to a request (nearest()'s)."""
    return np.hypot(*((logs - np.log([request.speed_m_s, request.step_length_m])) / unit).T)


# --- stored walk pieces (core.library.pieces builds and uses them) -------------------------------------
PIECES_FORMAT = 1  # walk_pieces.json's format
PIECES_MANIFEST = "walk_pieces.json"
PIECES_DIR = "walk_pieces"

# planner.yaml walk settings a transient step's NLP depends on (not in the library's config hash): the others are
# request limits and choices of which steps a walk takes, which do not change a stored step.
PIECE_WALK_SETTINGS = ("stand_duration_s", "termination_stand_duration_s", "smoothing_weight",
                       "standing_knee_flexion_min_rad", "termination_step_fraction")


def walk_hash(params: PlannerParams) -> str:
    """The hash of the walk settings the pieces' NLPs depend on (PIECE_WALK_SETTINGS)."""
    walk = asdict(params.walk)
    return hashlib.sha256(json.dumps({k: walk[k] for k in PIECE_WALK_SETTINGS}, sort_keys=True).encode()
                          ).hexdigest()[:16]


def piece_key(entry_key: str, kind: str, dst_key: str | None = None) -> str:
    """<entry>-initiation, <entry>-termination, <entry>-to-<destination's speed and step>-transition."""
    return f"{entry_key}-{kind}" if dst_key is None else f"{entry_key}-to-{dst_key.split('-', 2)[2]}-{kind}"


def _tupled(request: PlanRequest) -> PlanRequest:
    """A request read back from JSON: its boundary states as tuples."""
    return replace(request, start_state=None if request.start_state is None else tuple(request.start_state),
                   end_state=None if request.end_state is None else tuple(request.end_state))


def pieces_manifest(path: Path) -> dict:
    """A library folder's walk-piece index ({} when it has none or it is unreadable)."""
    try:
        return json.loads((path / PIECES_MANIFEST).read_text())
    except (OSError, ValueError):
        return {}


def load_pieces(path: Path, manifest: dict, params: PlannerParams) -> tuple[dict[str, LibraryEntry], str]:
    """A library folder's verified walk pieces by key, and a sentence for the log (none stored, or refused)."""
    verified, _, message = read_pieces(path, manifest, params)
    return verified, message


def read_pieces(path: Path, manifest: dict, params: PlannerParams
                ) -> tuple[dict[str, LibraryEntry], dict[str, LibraryEntry], str]:
    """The walk-piece index read once: its verified pieces by key; the transitions its build found the solver
    failing on at every timing and mesh (status solver_failed), by key (a walk between those entries' own plans
    splits them at once: walk.StoredSteps.infeasible); a sentence for the log."""
    rows, refusal = _piece_rows(path, manifest, params)
    if refusal is not None:
        return {}, {}, refusal
    verified, infeasible = {}, {}
    for row in rows:
        meta = {k: v for k, v in row.items() if k != "file"}
        if row.get("status") == "verified":
            entry = LibraryEntry.from_meta(meta, path / row["file"])
            verified[entry.key] = replace(entry, request=_tupled(entry.request))
        elif row.get("status") == "solver_failed" and str(meta["request"].get("gait_type", "")).endswith(
                "/transition"):
            entry = LibraryEntry.from_meta(meta)
            infeasible[entry.key] = replace(entry, request=_tupled(entry.request))
    return verified, infeasible, f"{len(verified)} stored walk pieces"


def _piece_rows(path: Path, manifest: dict, params: PlannerParams) -> tuple[list[dict], str | None]:
    """The walk-piece index's rows when it belongs to this library and walk section (else none, and why)."""
    m = pieces_manifest(path)
    if not m:
        return [], "no stored walk pieces"
    if m.get("format_version") != PIECES_FORMAT or m.get("config_hash") != manifest.get("config_hash") \
            or m.get("walk_hash") != walk_hash(params):
        return [], (f"stored walk pieces not used: built for library {m.get('config_hash')}, walk section "
                    f"{m.get('walk_hash')} (today {manifest.get('config_hash')}, {walk_hash(params)}): rebuild "
                    f"them (biped-planner library pieces {path})")
    return list(m.get("pieces", [])), None
