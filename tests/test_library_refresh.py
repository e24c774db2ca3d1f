"""`library refresh` (core.library.maintain.refresh_entries): an entry today's gate refuses (here: its stored
solution moved off its NLP's constraints, as a change of the NLP's rows leaves the old optima) is re-solved from
itself and passes again; an entry the gate passes is left as it is."""

from __future__ import annotations

import json

import numpy as np
import pytest

from biped_planner.core.errors import VerificationError
from biped_planner.core.library.build import build_library
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.maintain import refresh_entries
from biped_planner.core.library.store import MANIFEST, POINTS_DIR, LibraryGrid, restore_entry
from biped_planner.core.planner import Planner
from biped_planner.core.pool import PlannerSpec

pytestmark = pytest.mark.slow


def test_an_entry_the_gate_refuses_is_re_solved_from_itself_and_one_it_passes_is_kept(tmp_path):
    grid = LibraryGrid(speeds_m_s=(0.5119, 0.55), step_lengths_m=(0.4095,), gaits=("two_phase",), profiles=("paper",))
    assert build_library(tmp_path, grid, spec=PlannerSpec(), workers=1, neighbour_passes=0).verified == 2
    planner = Planner()
    broken, kept = GaitLibrary.load(tmp_path).entries
    broken.load_arrays()
    objective = broken.objective
    broken.raw_solution = broken.raw_solution + 1e-4  # off its collocation constraints: refused by the gate
    broken.write(tmp_path / POINTS_DIR)
    with pytest.raises(VerificationError, match="constraints at collocation points"):
        restore_entry(planner, next(e for e in GaitLibrary.load(tmp_path).entries if e.key == broken.key).load_arrays())
    kept_bytes = (tmp_path / POINTS_DIR / f"{kept.key}.npz").read_bytes()

    solved, refused, _ = refresh_entries(tmp_path)

    assert (solved, refused) == (1, 0)
    library = GaitLibrary.load(tmp_path)
    again = next(e for e in library.entries if e.key == broken.key).load_arrays()
    plan = restore_entry(planner, again)  # passes today's gate
    assert not plan.verification_failures and again.sensitivity is not None
    assert again.objective == pytest.approx(objective, rel=1e-6)
    assert not np.allclose(again.raw_solution, broken.raw_solution)
    assert (tmp_path / POINTS_DIR / f"{kept.key}.npz").read_bytes() == kept_bytes  # untouched
    rows = {r["key"]: r for r in json.loads((tmp_path / MANIFEST).read_text())["entries"]}
    assert rows[broken.key]["status"] == "verified"
