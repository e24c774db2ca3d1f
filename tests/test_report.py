"""Report, sweep drawing and results table from bags recorded in the test (no node needed)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]
pytest.importorskip("rclpy")


@pytest.fixture(scope="module")
def recorded(planner, params, tmp_path_factory):
    from biped_planner.analysis.studies import solve_and_record
    from biped_planner.core.request import PlanRequest

    bag_dir = tmp_path_factory.mktemp("bags")
    out = {}
    for gait in ("two_phase", "three_phase"):
        r = solve_and_record(planner, PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m), bag_dir)
        assert r.success, r.message
        out[gait] = r
    return out


def test_report_writes_every_figure(recorded, tmp_path):
    from biped_planner.analysis.report import report

    written = report([Path(r.bag) for r in recorded.values()], tmp_path)
    names = {"joint_angles.png", "joint_velocities.png", "stick_diagram.png", "hip_height.png", "zmp.png",
             "torques_forces.png"}
    assert len(written) == 2
    for files in written.values():
        assert {f.name for f in files} == names
        for f in files:
            data = f.read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 15_000  # a drawn plot, not an empty canvas


def test_results_table_numbers_are_the_bag_metrics(recorded):
    from biped_planner.analysis.report import load_bag
    from biped_planner.analysis.studies import Outcome, results_markdown

    data = {g: load_bag(Path(r.bag)) for g, r in recorded.items()}
    randoms = [Outcome("two_phase", 0.5, "random", 0, False, "Infeasible_Problem_Detected", 12, 0.5),
               Outcome("three_phase", 0.5, "random", 0, True, "Solve_Succeeded", 80, 6.0, 75.0)]
    text = results_markdown(recorded, data, randoms, list(recorded.values()), 60.0)
    for g, d in data.items():
        m = d.metrics
        row_energy = next(line for line in text.splitlines() if line.startswith("| mechanical work per step"))
        assert f"{m.energy:.2f}" in row_energy
        row_margin = next(line for line in text.splitlines() if line.startswith("| ZMP margin at DSP -> SSP"))
        assert f"{m.transition_margin:.4f}" in row_margin
        assert m.energy == pytest.approx(recorded[g].energy_j)
    ratio = data["three_phase"].metrics.energy / data["two_phase"].metrics.energy
    assert f"{ratio:.3f}" in text
    assert "| two_phase | 0 / 1 |" in text and "| three_phase | 1 / 1 |" in text
    assert "Infeasible_Problem_Detected" in text


def test_report_on_a_damaged_bag_fails_clearly(recorded, tmp_path):
    from biped_planner.analysis.report import report
    from biped_planner.bags.rosbag import BagError, mcap_path

    src = mcap_path(Path(recorded["two_phase"].bag))
    for name, data in (("truncated", src.read_bytes()[:5000]), ("garbage", b"\x89MCAP0\r\n" + b"\xff" * 4000)):
        bag = tmp_path / name
        bag.mkdir()
        (bag / f"{name}_0.mcap").write_bytes(data)
        with pytest.raises(BagError, match="damaged or truncated|not a biped_planner"):
            report([bag], tmp_path / "out")
