"""The benchmark runs end to end in a tiny configuration (so it cannot rot); it asserts no timings."""

from __future__ import annotations

import pytest

from biped_planner.analysis.bench import BenchConfig, markdown, run_bench

pytestmark = pytest.mark.slow


def test_bench_tiny_configuration_reports_every_figure():
    cfg = BenchConfig(repeats=1, random_guesses=1, neighbours=(0.05,), baseline_time_limit_s=2.0,
                      intervals_per_phase=4)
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
