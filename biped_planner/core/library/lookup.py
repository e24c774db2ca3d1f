"""The library in use: a loaded folder's verified entries, the nearest-entry look-up, restored start plans
(cached), the warm-up; load_library for a library_dir setting."""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..config import PlannerParams, RobotParams, load_planner, load_robot
from ..errors import PlannerError
from ..gaits import GAIT_TYPES
from ..request import PlanRequest
from .store import (
    FORMAT_VERSION,
    MANIFEST,
    SAME_VALUE_REL,
    LibraryEntry,
    LibraryError,
    LibraryGrid,
    config_hash,
    grid_distance,
    library_path,
    mesh_of,
    read_pieces,
    restore_entry,
)

if TYPE_CHECKING:
    from ..planner import Planner
    from ..solution import GaitPlan

# Restored start plans kept per library, at least every entry (a restore costs one gate check): at 256 the
# node's warm-up (395 entries, default profile first) evicted the entries walks then restored again, 0.17 s each.
RESTORED_CACHE_SIZE = 256


# --- use ---------------------------------------------------------------------------------------------
class GaitLibrary:
    """A loaded library: its verified entries, nearest-entry look-up, restored start plans (cached)."""

    def __init__(self, path: Path, manifest: dict, entries: list[LibraryEntry],
                 pieces: dict[str, LibraryEntry] | None = None, pieces_message: str = "no stored walk pieces",
                 infeasible: dict[str, LibraryEntry] | None = None) -> None:
        self.path, self.manifest = path, manifest
        self.pieces = dict(pieces or {})  # stored walk pieces by key (library.pieces)
        self.infeasible = dict(infeasible or {})  # transitions the pieces build found infeasible, by key
        self.pieces_message = pieces_message
        self._piece_plans: dict[tuple[int, str], GaitPlan] = {}
        self.grid = LibraryGrid.from_json(manifest["grid"])
        self.entries = [e for e in entries if e.verified]
        self._index: dict[tuple[str, str], tuple[list[LibraryEntry], np.ndarray]] = {}
        for gait, profile in {(e.request.gait_type, e.request.profile) for e in self.entries}:
            mine = [e for e in self.entries if (e.request.gait_type, e.request.profile) == (gait, profile)]
            logs = np.log([[e.request.speed_m_s, e.request.step_length_m] for e in mine])
            self._index[(gait, profile)] = (mine, logs)
        self._unit = np.array(self.grid.log_steps())
        self.meshes: dict[tuple[str, str], tuple[int, ...]] = self._common_meshes()
        self._restored: OrderedDict[tuple[int, str], GaitPlan] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def load(path: str | Path, robot: RobotParams | None = None, params: PlannerParams | None = None) -> GaitLibrary:
        """Read a library folder; refuses another format version or a library built for other parameters."""
        path = Path(path)
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise LibraryError(f"{path}: no readable gait library ({exc})") from exc
        if manifest.get("format_version") != FORMAT_VERSION:
            raise LibraryError(f"{path}: library format {manifest.get('format_version')}, this code reads "
                               f"{FORMAT_VERSION}: rebuild it (biped-planner library build)")
        digest = config_hash(robot or load_robot(), params or load_planner(),
                             tuple(LibraryGrid.from_json(manifest["grid"]).profiles))
        if manifest.get("config_hash") != digest:
            raise LibraryError(f"{path}: built for config {manifest.get('config_hash')}, robot.yaml + planner.yaml "
                               f"now hash to {digest}: rebuild it (biped-planner library build --out {path})")
        entries = [LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
                   for row in manifest["entries"]]
        pieces, infeasible, message = read_pieces(path, manifest, params or load_planner())
        return GaitLibrary(path, manifest, entries, pieces, message, infeasible)

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def profiles(self) -> tuple[str, ...]:
        """The profiles of the verified entries, in the grid's order."""
        held = {e.request.profile for e in self.entries}
        return tuple(p for p in self.grid.profiles if p in held)

    def _common_meshes(self) -> dict[tuple[str, str], tuple[int, ...]]:
        """Per (gait, profile), the build's common mesh (else the counts most of its entries use): the node
        builds these."""
        stored = {k: tuple(c) for k, c in self.manifest.get("common_counts", {}).items()}
        out = {}
        for gait, profile in sorted({(e.request.gait_type, e.request.profile) for e in self.entries}):
            counts = [e.counts for e in self.entries if (e.request.gait_type, e.request.profile) == (gait, profile)]
            out[(gait, profile)] = mesh_of(stored, gait, profile) or max(set(counts), key=counts.count)
        return out

    def meshes_of(self, profile: str) -> dict[str, tuple[int, ...]]:
        """Per gait, the common mesh of a profile's entries (Planner.warm_up's start_meshes)."""
        return {g: c for (g, p), c in self.meshes.items() if p == profile}

    def nearest(self, request: PlanRequest, on_common_mesh_within: float | None = None
                ) -> tuple[LibraryEntry, float] | None:
        """The entry of the same gait and profile nearest in (log speed, log step length), and the distance in
        grid steps; None when the library holds none. The request must be validated (profile filled in).
        on_common_mesh_within: prefer the nearest entry on the gait's common mesh (its NLP is built at
        start-up) when it is at most this many grid steps farther than the nearest of all."""
        found = self._distances(request)
        if found is None:
            return None
        mine, d = found
        i = int(np.argmin(d))
        if on_common_mesh_within is not None:
            common = self.meshes.get((request.gait_type, request.profile))
            on = np.array([e.counts == common for e in mine])
            if on.any():
                j = int(np.argmin(np.where(on, d, np.inf)))
                if d[j] <= d[i] + on_common_mesh_within:
                    i = j
        return mine[i], float(d[i])

    def nearest_k(self, request: PlanRequest, k: int) -> list[tuple[LibraryEntry, float]]:
        """The k entries of the same gait and profile nearest in (log speed, log step length), nearest first, with
        their distances in grid steps (whatever their meshes)."""
        found = self._distances(request)
        if found is None:
            return []
        mine, d = found
        return [(mine[i], float(d[i])) for i in np.argsort(d, kind="stable")[:k]]

    def _distances(self, request: PlanRequest) -> tuple[list[LibraryEntry], np.ndarray] | None:
        """The entries of the request's gait and profile and their distances from it in grid steps (None: none)."""
        found = self._index.get((request.gait_type, request.profile))
        if found is None:
            return None
        mine, logs = found
        return mine, grid_distance(logs, self._unit, request)

    def distances_to(self, request: PlanRequest, points: list[tuple[float, float]]) -> np.ndarray:
        """Distances in grid steps (nearest()'s) from (speed (m/s), step length (m)) points to a request."""
        return grid_distance(np.log(np.asarray(points, dtype=float).reshape(-1, 2)), self._unit, request)

    def exact(self, request: PlanRequest, found: tuple[LibraryEntry, float] | None = None) -> LibraryEntry | None:
        """The entry whose request equals this validated one (same point, weight and clearance), if any.
        found: nearest(request), when the caller has it already."""
        found = found or self.nearest(request)
        if found is None:
            return None
        r = found[0].request

        def same(a: float, b: float) -> bool:
            return abs(a - b) <= SAME_VALUE_REL * max(abs(a), abs(b), 1.0)

        fields = ("speed_m_s", "step_length_m", "weight", "clearance_height_m")
        return found[0] if all(same(getattr(r, f), getattr(request, f)) for f in fields) else None

    def start_plan(self, planner: Planner, entry: LibraryEntry, fresh: bool = False) -> GaitPlan:
        """The entry restored as a GaitPlan for this planner, kept for the next use (fresh: gate it again)."""
        key = (id(planner), entry.key)
        with self._lock:
            if key in self._restored and not fresh:
                self._restored.move_to_end(key)
                return self._restored[key]
        plan = restore_entry(planner, entry)
        with self._lock:
            self._restored[key] = plan
            while len(self._restored) > max(RESTORED_CACHE_SIZE, len(self.entries)):
                self._restored.popitem(last=False)
        return plan

    def piece_plan(self, planner: Planner, piece: LibraryEntry) -> GaitPlan:
        """A stored walk piece restored as a GaitPlan for this planner (gated once, then kept)."""
        key = (id(planner), piece.key)
        with self._lock:
            if key in self._piece_plans:
                return self._piece_plans[key]
        plan = restore_entry(planner, piece)
        with self._lock:
            self._piece_plans[key] = plan
        return plan

    def restore_pieces(self, planner: Planner, profiles: tuple[str, ...] | None = None,
                       lock: AbstractContextManager | None = None) -> int:
        """Restore and gate every stored walk piece (of these profiles) once and keep it; the number that pass."""
        return _restore_each([p for p in self.pieces.values() if profiles is None or p.request.profile in profiles],
                             lambda piece: self.piece_plan(planner, piece), lock)

    def warm_up(self, planner: Planner, gait_types: tuple[str, ...] = GAIT_TYPES) -> int:
        """Build the NLPs and start solvers of every mesh the entries use (one start per mesh: a few
        iterations), so no request pays a build; the number of meshes warmed."""
        meshes: dict[tuple[str, tuple[int, ...], str], LibraryEntry] = {}
        for entry in self.entries:
            if entry.request.gait_type in gait_types:
                meshes.setdefault((entry.request.gait_type, entry.counts, entry.request.profile), entry)
        for entry in meshes.values():
            try:
                planner.plan(entry.request, start_from=self.start_plan(planner, entry), check_reachable=False)
            except PlannerError:
                pass  # the NLP is built all the same; the request will fall back if it fails again
        return len(meshes)

    def restore_all(self, planner: Planner, gait_types: tuple[str, ...] = GAIT_TYPES,
                    lock: AbstractContextManager | None = None, first_profile: str | None = None,
                    profiles: tuple[str, ...] | None = None) -> int:
        """Restore and gate every entry once and keep it, so that a request on a grid point costs no gate
        check; the number that pass. An entry that fails is judged again when requested (then refused).
        lock: held for each entry, not for the whole pass (a request waits for one restore at most).
        first_profile: that profile's entries go first (the node's default). profiles: only these (default
        all); the others are restored when first requested."""
        chosen = [e for e in sorted(self.entries, key=lambda e: e.request.profile != first_profile)
                  if e.request.gait_type in gait_types and (profiles is None or e.request.profile in profiles)]
        return _restore_each(chosen, lambda entry: self.start_plan(planner, entry), lock)

    def size_bytes(self) -> int:
        """Bytes on disk: manifest and point files."""
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())


def _restore_each(entries: list[LibraryEntry], restore, lock: AbstractContextManager | None) -> int:
    """restore(entry) for each, the lock held for each one (not the whole pass); the number that pass the gate."""
    passed = 0
    for entry in entries:
        with lock or nullcontext():
            try:
                restore(entry)
                passed += 1
            except PlannerError:
                pass
    return passed


@dataclass(frozen=True)
class LibraryLoad:
    """load_library's answer: the library (None: none configured, or refused) and a sentence for the log."""

    library: GaitLibrary | None
    message: str
    refused: bool = False  # a library was configured but cannot be used (plans go cold): worth a warning


def load_library(setting: str, robot: RobotParams, params: PlannerParams) -> LibraryLoad:
    """The gait library of a library_dir setting (see library_path) for this robot and these parameters."""
    path = library_path(setting)
    if path is None:
        return LibraryLoad(None, "no gait library: every plan starts from the default guess")
    try:
        library = GaitLibrary.load(path, robot, params)
    except LibraryError as exc:
        return LibraryLoad(None, f"gait library not used, plans go cold: {exc}", refused=True)
    return LibraryLoad(library, f"gait library {path}: {len(library)} verified plans, {library.pieces_message}")
