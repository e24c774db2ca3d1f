"""The benchmark runs end to end in a tiny configuration (so it cannot rot); it asserts no timings."""

from __future__ import annotations

import pytest

from biped_planner.analysis.bench import BenchConfig, markdown, run_bench

pytestmark = pytest.mark.slow


def test_bench_tiny_configuration_reports_every_figure():
    # The configured first mesh: at 4 (or 8) intervals per phase the gate fails even after refinement.
    cfg = BenchConfig(repeats=1, random_guesses=1, neighbours=(0.05,), baseline_time_limit_s=2.0)
    report = run_bench(cfg, gaits=("two_phase",), progress=lambda s: None)
    assert report["machine"]["cores"] and report["machine"]["casadi"]
    r = report["results"][0]
    for key in ("gait", "nlp_variables", "build_s", "speedup_vs_baseline"):
        assert key in r
    for block, keys in (("default_guess", ("median_s", "iterations", "mesh")),
                        ("first_mesh", ("median_s",)), ("random_guess", ("converged", "median_s")),
                        ("warm_start", ("median_s",)), ("baseline", ("median_s",))):
        for k in keys:
            assert k in r[block]
    assert r["default_guess"]["converged"] == 1 and r["default_guess"]["iterations"] > 0
    assert r["nlp_variables"] > 0 and r["hessian_nonzeros"] > 0
    assert r["random_guess"]["runs"] == 1 and r["warm_start"]["runs"] == 2
    assert r["baseline"]["iterations"] > 0 and r["speedup_vs_baseline"] > 0
    text = markdown(report)
    assert "| NLP variables / constraints |" in text and "speed-up vs baseline" in text


def test_bench_library_rows_tiny_configuration():
    cfg = BenchConfig(classic=False, library=True, library_requests=2, library_spacing=0.09,
                      library_speeds_m_s=(0.48, 0.52), library_step_lengths_m=(0.40, 0.40), pool_points=1,
                      library_workers=2)
    report = run_bench(cfg, gaits=("two_phase",), progress=lambda s: None)
    assert report["results"] == []
    lib = report["library"]
    build = lib["build"]
    assert lib["grid"]["points"] == 2 and build["verified"] == build["total"] == 2
    assert build["pool_points"] == 1 and build["ratio"] > 0 and build["projected_s"] > 0
    r = lib["gaits"]["two_phase"]
    assert r["requests"] == 2 and r["library"]["ok"] == r["cold"]["ok"] == 2
    assert sum(r["sources"].values()) == 2 and r["cost"]["compared"] == 2
    assert r["restored"]["ok"] == r["restored"]["runs"] == 2
    assert r["library"]["iterations_median"] < r["cold"]["iterations_median"]
    text = markdown(report)
    assert "## Gait library" in text and "grid point restored" in text and "Projected 10,000 points" in text


def test_replan_bench_tiny_configuration_reports_its_row():
    """bench --replan: one perturbed toe-off state re-planned through the gate, its row in the markdown."""
    from biped_planner.analysis.replan_bench import markdown as replan_markdown
    from biped_planner.analysis.replan_bench import measure_replan

    figures = measure_replan(1, ("two_phase",), progress=lambda s: None)
    g = figures["gaits"]["two_phase"]
    assert g["planned"] + g["failed"] + g["refused"] == 1 and g["step_duration_s"] > 0
    row = g["rows"][0]  # seed 0's first state: rates off by at most 0.13 rad/s, plannable
    assert row["outcome"] == "planned", row
    assert row["iterations"] > 0 and row["wall_s"] >= row["ipopt_s"] > 0
    assert "| two_phase |" in replan_markdown(figures, "biped-planner bench --replan 1")
