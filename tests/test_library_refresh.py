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
    grid = LibraryGrid(speeds_m_s=(0.5119,), step_lengths_m=(0.4095,), gaits=("two_phase",), profiles=("paper",))
    assert build_library(tmp_path, grid, spec=PlannerSpec(), workers=1, neighbour_passes=0).verified == 1
    planner = Planner()
    (entry,) = GaitLibrary.load(tmp_path).entries
    path = tmp_path / POINTS_DIR / f"{entry.key}.npz"
    stored = path.read_bytes()
    assert refresh_entries(tmp_path)[:2] == (0, 0)  # passes today's gate: left as it is
    assert path.read_bytes() == stored
    entry.load_arrays()
    objective = entry.objective
    entry.raw_solution = entry.raw_solution + 1e-4  # off its collocation constraints: refused by the gate
    entry.write(tmp_path / POINTS_DIR)
    with pytest.raises(VerificationError, match="constraints at collocation points"):
        restore_entry(planner, GaitLibrary.load(tmp_path).entries[0].load_arrays())

    solved, refused, _ = refresh_entries(tmp_path)

    assert (solved, refused) == (1, 0)
    again = GaitLibrary.load(tmp_path).entries[0].load_arrays()
    plan = restore_entry(planner, again)  # passes today's gate
    assert not plan.verification_failures and again.sensitivity is not None
    assert again.objective == pytest.approx(objective, rel=1e-6)
    assert not np.allclose(again.raw_solution, entry.raw_solution)
    rows = {r["key"]: r for r in json.loads((tmp_path / MANIFEST).read_text())["entries"]}
    assert rows[entry.key]["status"] == "verified"
