"""docs/walking/variants.md is what `walk-study --variants` makes of its committed variants.json, and its summary lines
count the runs (not text written for one outcome)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

from biped_planner.sim.walk_variants import VARIANTS, markdown

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_variants_page_is_its_json_rendered_and_counts_the_runs():
    report = json.loads((DOCS / "walking" / "variants.json").read_text())
    page = markdown(report, "biped-planner walk-study --variants --out docs")
    assert page == (DOCS / "walking" / "variants.md").read_text()
    for rate in (100.0, 200.0):
        stood = sum(r["stood"] for r in report["runs"] if r["rate_hz"] == rate)
        assert f"At {rate:g} Hz: {stood} of {len(VARIANTS)} variants stood." in page
    fell = copy.deepcopy(report)
    run = next(r for r in fell["runs"] if r["stood"])
    run.update(stood=False, walked=False, stop_reason="fell", t_stop_s=1.0)
    assert "fell (fell at 1.00 s)" in markdown(fell, "cmd")
    assert markdown(fell, "cmd") != markdown(report, "cmd")
