"""The derivatives handed to IPOPT (biped_planner.core.derivatives) are CasADi's own, entry by entry."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from biped_planner.core.derivatives import DERIVATIVE_OPTIONS, compiled, nlp_derivatives, point_functions
from biped_planner.core.gaits import make_gait
from biped_planner.core.transcription import GaitTranscription

CASES = [("two_phase", (3, 4), "paper"), ("three_phase", (3, 2, 3), "robust")]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One cache of compiled pieces for the module's tests (a phase's pieces compile once, a few seconds)."""
    return tmp_path_factory.mktemp("derivatives_cache")


def _transcription(model, params, gait, counts, profile) -> GaitTranscription:
    return GaitTranscription(model, make_gait(gait, params.dsp1_fraction_bounds), params, counts,
                             params.profile(profile))


def _reference(tr: GaitTranscription) -> dict[str, ca.Function]:
    """g, f and their derivatives over the whole NLP, as CasADi takes them by default."""
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", tr.g.numel())
    hess = ca.triu(ca.hessian(lam_f * tr.objective + ca.dot(lam_g, tr.g), tr.x)[0])
    return {"jac_g": ca.Function("ref_jac", [tr.x, tr.p], [tr.g, ca.jacobian(tr.g, tr.x)]),
            "grad_f": ca.Function("ref_grad", [tr.x, tr.p], [tr.objective, ca.gradient(tr.objective, tr.x)]),
            "hess_lag": ca.Function("ref_hess", [tr.x, tr.p, lam_f, lam_g], [hess])}


def _same(got: ca.DM, want: ca.DM, dense: bool = False) -> None:
    """Equal values; ours may hold a few more structural entries (a point at t = 0 is not known to be there
    symbolically, so e.g. its Jacobian has a zero column for its phase duration), never fewer."""
    if not dense:
        ours, theirs = (set(zip(*m.sparsity().get_triplet())) for m in (got, want))
        assert theirs <= ours and len(ours) - len(theirs) <= 0.001 * len(theirs)
    got, want = np.array(ca.densify(got)), np.array(ca.densify(want))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * max(1.0, float(np.max(np.abs(want)))))


@pytest.mark.parametrize("mode", ["assembled", "compiled"])
@pytest.mark.parametrize(("gait", "counts", "profile"), CASES)
def test_assembled_derivatives_equal_casadis_on_random_points_meshes_and_multipliers(
        model, params, cache, gait, counts, profile, mode):
    """g, f, the Jacobian, the gradient and the Hessian (same sparsity, same values to 1e-10 of the largest)
    at random variables, multipliers and non-uniform meshes: the durations' terms (three-phase DSP2 depends on
    DSP1's duration), the Simpson weights and the robust profile's landing cone included."""
    tr = _transcription(model, params, gait, counts, profile)
    ours, reference = nlp_derivatives(tr, mode, cache), _reference(tr)
    assert tuple(ours) == DERIVATIVE_OPTIONS  # what the FD baseline strips (analysis/bench.py)
    rng = np.random.default_rng(11)
    for _ in range(3):
        x = rng.uniform(-1.0, 1.0, tr.layout.size)
        for ph in tr.gait.phases:  # durations positive, as in any solve
            tr.layout.put(x, f"{ph.name}.duration", rng.uniform(0.05, 0.4))
        mesh = np.concatenate([rng.dirichlet(np.full(n, 3.0)) for n in counts])
        p = np.concatenate([[rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.6), rng.uniform(0.1, 0.9), 0.05, 0.6,
                             rng.uniform(0.3, 0.6)], mesh])
        lam_f, lam_g = rng.uniform(0.1, 2.0), rng.normal(size=tr.g.numel())
        for name, args in (("jac_g", (x, p)), ("grad_f", (x, p)), ("hess_lag", (x, p, lam_f, lam_g))):
            got, want = ours[name](*args), reference[name](*args)
            got, want = (got if isinstance(got, tuple) else (got,)), (want if isinstance(want, tuple) else (want,))
            for a, b in zip(got, want):
                _same(a, b, dense=name == "grad_f")


def test_compiled_pieces_are_cached_by_their_source(model, params, tmp_path):
    """A second request loads the same library (no compile); another phase gets its own file."""
    tr = _transcription(model, params, *CASES[1])
    ssp, dsp2 = (point_functions(tr, ph) for ph in (tr.gait.phases[0], tr.gait.phases[2]))
    compiled(ssp, tmp_path)
    first = {f.name: f.stat().st_mtime_ns for f in tmp_path.glob("*.so")}
    assert len(first) == 1
    again = compiled(ssp, tmp_path)
    assert {f.name: f.stat().st_mtime_ns for f in tmp_path.glob("*.so")} == first
    compiled(dsp2, tmp_path)
    assert len(list(tmp_path.glob("*.so"))) == 2
    hess = ssp["hess"]
    args = [np.linspace(0.1, 0.9, hess.size1_in(i)) for i in range(hess.n_in())]
    np.testing.assert_allclose(np.array(again["hess"](*args)), np.array(hess(*args)), rtol=1e-12, atol=1e-12)


def test_without_a_working_compiler_the_same_pieces_run_uncompiled(model, params, tmp_path, monkeypatch, caplog):
    """A machine without cc still plans: a warning, and the values of the "assembled" mode."""
    monkeypatch.setenv("CC", str(tmp_path / "no_such_cc"))
    tr = _transcription(model, params, *CASES[0])
    with caplog.at_level("WARNING", logger="biped_planner.core.derivatives"):
        ours = nlp_derivatives(tr, "compiled", tmp_path)
    assert "not compiled" in caplog.text and not list(tmp_path.glob("*.so"))
    x = np.linspace(-0.5, 0.5, tr.layout.size)
    p = np.concatenate([[0.7, 0.45, 0.5, 0.05, 0.6, 0.45], *(np.full(n, 1.0 / n) for n in tr.counts)])
    lam_g = np.linspace(-1.0, 1.0, tr.g.numel())
    _same(ours["hess_lag"](x, p, 1.0, lam_g), _reference(tr)["hess_lag"](x, p, 1.0, lam_g))


def test_unknown_derivatives_mode_is_refused(model, params, tmp_path):
    tr = _transcription(model, params, *CASES[0])
    with pytest.raises(ValueError, match="derivatives mode"):
        nlp_derivatives(tr, "casadi", tmp_path)
