"""The paper's transition margin on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.core.stability import signed_margin, transition_margin

FOOT = 0.16
STEP = 0.4095


def test_signed_margin_inside_outside_and_on_the_boundary():
    assert signed_margin(0.05, 0.0, 0.16) == pytest.approx(0.05)
    assert signed_margin(0.12, 0.0, 0.16) == pytest.approx(0.04)
    assert signed_margin(-0.01, 0.0, 0.16) == pytest.approx(-0.01)
    assert signed_margin(0.20, 0.0, 0.16) == pytest.approx(-0.04)
    assert signed_margin(0.0, 0.0, 0.16) == 0.0
    assert np.allclose(signed_margin(np.array([0.08, 0.3]), 0.0, 0.16), [0.08, -0.14])


def test_two_phase_margin_never_exceeds_zero():
    """DSP1 polygon [rear toe, front heel] meets the SSP polygon [heel, toe] in the heel point only."""
    dsp1 = (FOOT - STEP, 0.0)
    ssp = (0.0, FOOT)
    for z in np.linspace(-0.3, 0.2, 101):
        assert transition_margin(z, z, dsp1, ssp) <= 0.0
    assert transition_margin(0.0, 0.0, dsp1, ssp) == 0.0
    assert transition_margin(-0.002, 0.001, dsp1, ssp) == pytest.approx(-0.002)


def test_three_phase_margin_is_distance_to_the_ssp_polygon():
    """DSP2 polygon [rear toe, front toe] meets the SSP polygon in the whole support foot."""
    dsp2 = (FOOT - STEP, FOOT)
    ssp = (0.0, FOOT)
    assert transition_margin(0.053, 0.053, dsp2, ssp) == pytest.approx(0.053)
    # The worse one-sided value counts.
    assert transition_margin(0.053, 0.02, dsp2, ssp) == pytest.approx(0.02)
    assert transition_margin(0.10, 0.13, dsp2, ssp) == pytest.approx(0.03)
    # Outside the intersection (behind the heel, but still inside the DSP2 polygon): negative.
    assert transition_margin(-0.01, 0.05, dsp2, ssp) == pytest.approx(-0.01)
