"""The NLP's derivatives for IPOPT, assembled from per-point pieces compiled to C.

CasADi's default derivatives are SX functions of the whole NLP run by its virtual machine (the Hessian alone
about a quarter of an iteration, docs/benchmark.md, round 8), too large to compile whole (28 MB of C for the
Hessian of a 20-interval mesh). The NLP splits into
- the path terms of each point: its equations of motion and inequalities, and its running cost times its
  Simpson weight (duration * mesh coefficient). They depend on the point's variables and on the durations its
  times depend on (its phase's, and the earlier phases' of its group). Per phase, three small functions give
  their Jacobian, cost gradient and Lagrangian Hessian; they are compiled to C once per machine (cached on
  disk, keyed by their source) and mapped over the points;
- the rest of g (collocation, interpolation, linkage, duration sums): small SX functions.
Constant 0/1 matrices add the pieces' non-zeros into the patterns IPOPT takes (nlpsol's `jac_g`, `grad_f`,
`hess_lag`: the Hessian's upper triangle).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .config import DERIVATIVE_MODES
from .gaits import Phase
from .transcription import (
    POINT_BLOCKS,
    WHOLE_INTERVAL_ROWS,
    GaitTranscription,
    point_time_matrix,
    simpson_weight_matrix,
)

CACHE_ENV = "BIPED_PLANNER_CACHE_DIR"  # where compiled pieces are kept (default ~/.cache/biped_planner)
COMPILE_FLAGS = ("-O2", "-shared", "-fPIC")
DERIVATIVE_OPTIONS = ("jac_g", "grad_f", "hess_lag")  # the nlpsol options nlp_derivatives returns
_log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """Folder of the compiled pieces (BIPED_PLANNER_CACHE_DIR, else XDG_CACHE_HOME or ~/.cache)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "biped_planner" / "derivatives"


def _earlier_in_group(tr: GaitTranscription, phase: Phase) -> list[Phase]:
    """The phases of the same group before this one (their durations shift its group time)."""
    phases = tr.gait.phases
    return [ph for ph in phases[:phases.index(phase)] if ph.group == phase.group]


def point_functions(tr: GaitTranscription, phase: Phase) -> dict[str, ca.Function]:
    """Per point of a phase, with v = (the point's scaled q, qd, qdd, u, lam; the phase duration; the earlier
    durations of its group), tau its time as a fraction of the phase, p the request's parameters and w its
    cost weight (Simpson coefficient, times lam_f for the Hessian):
    - "jac": (v, tau, p) -> (its rows of g: eq, then the NLP's ineq rows; their Jacobian's non-zeros);
    - "grad": (v, w, tau, p) -> (w * duration * cost, its gradient);
    - "hess": (v, lam_eq, lam_ineq, w, tau, p) -> the upper triangle of the Hessian of
      lam_eq' eq + lam_ineq' ineq + w * duration * cost (non-zeros).
    Each carries `local_sparsity`, the pattern its non-zeros fill."""
    fn, layout = tr.path_functions[phase.name], tr.layout
    parts = {b: ca.SX.sym(b, layout.blocks[f"{phase.name}.{b}"][1]) for b in POINT_BLOCKS}
    dur = ca.SX.sym("duration")
    earlier = ca.SX.sym("earlier_durations", len(_earlier_in_group(tr, phase)))
    v = ca.vertcat(*parts.values(), dur, earlier)
    lam_eq = ca.SX.sym("lam_eq", fn.size1_out("eq"))
    lam_ineq = ca.SX.sym("lam_ineq", len(fn.nlp_ineq_rows))
    weight, tau = ca.SX.sym("w"), ca.SX.sym("tau")
    p = ca.SX.sym("p", tr.p_request.numel())
    t_phase = dur * tau
    t_group = ca.sum1(earlier) + t_phase if earlier.numel() else t_phase
    eq, ineq, cost, _, _ = fn(*(parts[b] * layout.scales[f"{phase.name}.{b}"] for b in POINT_BLOCKS), t_phase,
                              t_group, tr.group_duration(phase, p, dur), p)
    rows = ca.vertcat(eq, ineq[fn.nlp_ineq_rows])
    jac = ca.jacobian(rows, v)
    cost_term = weight * dur * cost
    lagrangian = ca.dot(lam_eq, eq) + ca.dot(lam_ineq, ineq[fn.nlp_ineq_rows]) + cost_term
    hess = ca.triu(ca.hessian(lagrangian, v)[0])
    name = f"point_{phase.name}"
    out = {
        "jac": ca.Function(f"{name}_jac", [v, tau, p], [rows, jac.nz[:]]),
        "grad": ca.Function(f"{name}_grad", [v, weight, tau, p], [cost_term, ca.gradient(cost_term, v)]),
        "hess": ca.Function(f"{name}_hess", [v, lam_eq, lam_ineq, weight, tau, p], [hess.nz[:]]),
    }
    for key, sp in (("jac", jac.sparsity()), ("grad", ca.Sparsity.dense(v.numel(), 1)), ("hess", hess.sparsity())):
        out[key].local_sparsity = sp  # type: ignore[attr-defined]
    return out


def compiled(functions: dict[str, ca.Function], directory: Path | None = None) -> dict[str, ca.Function]:
    """The functions compiled into one shared library, cached under `directory` by a hash of their expression
    graphs, the compiler, its flags and CasADi's version (a stale or foreign entry is never reused). Raises RuntimeError
    without a C compiler, OSError or CalledProcessError when compiling fails."""
    directory = Path(directory or cache_dir())
    directory.mkdir(parents=True, exist_ok=True)
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise RuntimeError("no C compiler (cc / gcc) to compile the NLP's derivatives with")
    stem = "_".join(sorted(f.name() for f in functions.values()))[:80]
    # The key: the functions' serialized expression graphs (their C source follows from them), the compiler, its
    # flags and CasADi's version; the C source is generated only when the library is missing.
    recipe = " ".join((compiler, *COMPILE_FLAGS, ca.__version__)).encode()
    graphs = "".join(functions[k].serialize() for k in sorted(functions)).encode()
    key = hashlib.sha256(graphs + recipe).hexdigest()[:16]
    library = directory / f"{stem}_{key}.so"
    if not library.exists():
        with tempfile.TemporaryDirectory(dir=directory) as tmp:
            gen = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
            for f in functions.values():
                gen.add(f)
            gen.generate(f"{tmp}/")
            source = Path(tmp) / f"{stem}.c"
            _log.info("compiling %s (once per machine) into %s", stem, library)
            built = Path(tmp) / library.name
            subprocess.run([compiler, *COMPILE_FLAGS, str(source), "-o", str(built), "-lm"], check=True,
                           capture_output=True, text=True)
            os.replace(built, library)  # atomic: concurrent processes never load a half-written file
    out = {k: ca.external(f.name(), str(library)) for k, f in functions.items()}
    for k, f in functions.items():
        out[k].local_sparsity = f.local_sparsity  # type: ignore[attr-defined]
    return out


@dataclass
class _Pieces:
    """Non-zeros of several pieces and where each lands in one sparse matrix."""

    shape: tuple[int, int]
    values: list[ca.MX]
    rows: list[np.ndarray]
    cols: list[np.ndarray]

    def add(self, values: ca.MX, rows: np.ndarray, cols: np.ndarray) -> None:
        self.values.append(ca.vec(values))
        self.rows.append(np.asarray(rows).ravel(order="F"))
        self.cols.append(np.asarray(cols).ravel(order="F"))

    def summed(self) -> ca.MX:
        """One sparse matrix: entries landing on the same place add up (pattern = the union, column-major)."""
        nrow = self.shape[0]
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        keys, position = np.unique(cols * nrow + rows, return_inverse=True)
        pattern = ca.Sparsity.triplet(nrow, self.shape[1], (keys % nrow).tolist(), (keys // nrow).tolist())
        adder = ca.DM(ca.Sparsity.triplet(len(keys), len(rows), position.tolist(), list(range(len(rows)))), 1.0)
        return ca.MX(pattern, ca.mtimes(adder, ca.vertcat(*self.values)))


def _between_points(values: ca.MX, jac_nz: ca.MX, whole: list[int], local_rows: np.ndarray,
                    global_rows: np.ndarray, global_cols: np.ndarray, jac: _Pieces) -> tuple[ca.MX, ca.MX]:
    """transcription.between_points_rows on the compiled pieces: the midpoint value of each row in `whole` (NLP
    ineq rows) becomes 2 g_m - (g_0 + g_1) / 2, and so does its Jacobian (the knots' entries added to `jac` at the
    midpoint's row, its own doubled). Those rows are linear in the variables (GaitTranscription checks), so the
    Lagrangian's Hessian is unchanged. Returns the values and the per-point Jacobian entries to add."""
    n_in, npts = values.shape
    k0, km, k1 = np.arange(0, npts - 1, 2), np.arange(1, npts, 2), np.arange(2, npts, 2)
    combine = np.eye(npts)  # values @ combine: column m = 2 g_m - (g_0 + g_1) / 2
    combine[km, km], combine[k0, km], combine[k1, km] = 2.0, -0.5, -0.5
    mask = np.zeros((n_in, 1))
    mask[whole] = 1.0
    out = values + ca.mtimes(ca.DM(mask) * values, ca.DM(combine - np.eye(npts)))
    entries = np.flatnonzero(np.isin(local_rows, whole))
    scale = np.ones((len(local_rows), npts))
    scale[np.ix_(entries, km)] = 2.0
    for knots in (k0, k1):
        jac.add(-0.5 * jac_nz[entries.tolist(), knots.tolist()], global_rows[np.ix_(entries, km)],
                global_cols[entries][:, knots])
    return out, jac_nz * ca.DM(scale)


def nlp_derivatives(tr: GaitTranscription, mode: str = "compiled",
                    directory: Path | None = None) -> dict[str, ca.Function]:
    """nlpsol options `jac_g` ((x, p) -> g, its Jacobian), `grad_f` ((x, p) -> f, its gradient) and `hess_lag`
    ((x, p, lam_f, lam_g) -> upper triangle of the Lagrangian's Hessian) for this NLP. mode "compiled": the
    per-point pieces in C (falls back to "assembled", logged, when they cannot be compiled)."""
    if mode not in DERIVATIVE_MODES[:2]:
        raise ValueError(f"derivatives mode {mode!r} builds no functions; expected one of {DERIVATIVE_MODES[:2]}")
    layout, nx, ng = tr.layout, tr.layout.size, int(tr.g.numel())
    x, p = ca.MX.sym("x", nx), ca.MX.sym("p", tr.p.numel())
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
    offsets = dict(zip((b.name for b in tr.constraint_blocks),
                       np.cumsum([0] + [b.size for b in tr.constraint_blocks]).tolist()))
    n_request = int(tr.p_request.numel())
    mesh_offset = n_request
    jac, grad, hess = _Pieces((ng, nx), [], [], []), _Pieces((nx, 1), [], [], []), _Pieces((nx, nx), [], [], [])
    g_blocks: dict[str, ca.MX] = {}
    cost_terms = []
    for ph, n in zip(tr.gait.phases, tr.counts):
        npts = 2 * n + 1
        fns = point_functions(tr, ph)
        if mode == "compiled":
            try:
                fns = compiled(fns, directory)
            except (RuntimeError, OSError, subprocess.CalledProcessError) as err:
                detail = getattr(err, "stderr", "") or err
                _log.warning("NLP derivatives not compiled (%s); evaluated in CasADi's virtual machine", detail)
                mode = "assembled"
        # Global index of each entry of v, per point (columns).
        columns = []
        for b in POINT_BLOCKS:
            off, size, _ = layout.blocks[f"{ph.name}.{b}"]
            columns.append(off + np.arange(size)[:, None] + size * np.arange(npts)[None, :])
        for d in (ph, *_earlier_in_group(tr, ph)):
            columns.append(np.full((1, npts), layout.blocks[f"{d.name}.duration"][0]))
        index = np.vstack(columns)
        v = ca.reshape(x[index.ravel(order="F").tolist()], index.shape[0], npts)
        frac = p[mesh_offset:mesh_offset + n]
        mesh_offset += n
        tau = ca.mtimes(point_time_matrix(n), frac).T
        simpson = ca.mtimes(simpson_weight_matrix(n), frac).T
        p_points = ca.repmat(p[:n_request], 1, npts)
        n_eq = fns["hess"].size1_in(1)
        n_in = fns["hess"].size1_in(2)
        eq_off, in_off = offsets[f"{ph.name}.path_eq"], offsets[f"{ph.name}.path_ineq"]
        # Constraints and their Jacobian: row r of point i is path_eq row eq_off + i n_eq + r, or path_ineq's.
        rows_values, jac_nz = fns["jac"].map(npts)(v, tau, p_points)
        g_blocks[f"{ph.name}.path_eq"] = ca.vec(rows_values[:n_eq, :])
        r, c = (np.asarray(a) for a in fns["jac"].local_sparsity.get_triplet())
        point = np.arange(npts)[None, :]
        global_rows = np.where(r[:, None] < n_eq, eq_off + point * n_eq + r[:, None],
                               in_off + point * n_in + (r[:, None] - n_eq))
        fn = tr.path_functions[ph.name]
        whole = [j for j, i in enumerate(fn.nlp_ineq_rows) if fn.ineq_names[i] in WHOLE_INTERVAL_ROWS]
        if whole and npts >= 3:
            g_in, jac_nz = _between_points(rows_values[n_eq:, :], jac_nz, whole, r - n_eq, global_rows,
                                           index[c], jac)
        else:
            g_in = rows_values[n_eq:, :]
        g_blocks[f"{ph.name}.path_ineq"] = ca.vec(g_in)
        jac.add(jac_nz, global_rows, index[c])
        # Objective and gradient.
        cost, cost_grad = fns["grad"].map(npts)(v, simpson, tau, p_points)
        cost_terms.append(ca.sum2(cost))
        grad.add(cost_grad, index, np.zeros_like(index))
        # Hessian (upper triangle: a pair of variables lands at (min, max) of their global indices).
        lam_eq = ca.reshape(lam_g[eq_off:eq_off + n_eq * npts], n_eq, npts)
        lam_in = ca.reshape(lam_g[in_off:in_off + n_in * npts], n_in, npts)
        hess_nz = fns["hess"].map(npts)(v, lam_eq, lam_in, lam_f * simpson, tau, p_points)
        r, c = (np.asarray(a) for a in fns["hess"].local_sparsity.get_triplet())
        hess.add(hess_nz, np.minimum(index[r], index[c]), np.maximum(index[r], index[c]))
    # The rest of g: small, differentiated in SX.
    path = set(g_blocks)
    rest = np.concatenate([np.arange(offsets[b.name], offsets[b.name] + b.size)
                           for b in tr.constraint_blocks if b.name not in path])
    g_rest = tr.g[rest.tolist()]
    jac_rest = ca.jacobian(g_rest, tr.x)
    lam_rest = ca.SX.sym("lam_rest", len(rest))
    hess_rest = ca.triu(ca.hessian(ca.dot(lam_rest, g_rest), tr.x)[0])
    rest_values, rest_jac = ca.Function(f"rest_jac_{tr.gait.ident}", [tr.x, tr.p], [g_rest, jac_rest.nz[:]])(x, p)
    rest_hess = ca.Function(f"rest_hess_{tr.gait.ident}", [tr.x, tr.p, lam_rest], [hess_rest.nz[:]])(
        x, p, lam_g[rest.tolist()])
    r, c = (np.asarray(a) for a in jac_rest.sparsity().get_triplet())
    jac.add(rest_jac, rest[r], c)
    r, c = (np.asarray(a) for a in hess_rest.sparsity().get_triplet())
    hess.add(rest_hess, r, c)
    # A transient step's smoothing term of the objective (quadratic, small): in SX too.
    if not ca.SX(tr.smoothing).is_zero():
        sm = ca.SX(tr.smoothing)
        sm_grad, sm_hess = ca.gradient(sm, tr.x), ca.triu(ca.hessian(sm, tr.x)[0])
        sm_value, sm_g = ca.Function(f"smooth_grad_{tr.gait.ident}", [tr.x, tr.p], [sm, sm_grad])(x, p)
        sm_h = ca.Function(f"smooth_hess_{tr.gait.ident}", [tr.x, tr.p], [sm_hess.nz[:]])(x, p)
        cost_terms.append(sm_value)
        grad.add(ca.densify(sm_g), np.arange(nx)[:, None], np.zeros((nx, 1), dtype=int))
        r, c = (np.asarray(a) for a in sm_hess.sparsity().get_triplet())
        hess.add(lam_f * sm_h, r, c)
    # g in the NLP's block order.
    parts, start = [], 0
    for b in tr.constraint_blocks:
        if b.name in path:
            parts.append(g_blocks[b.name])
        else:
            parts.append(rest_values[start:start + b.size])
            start += b.size
    g = ca.vertcat(*parts)
    f = sum(cost_terms)
    name = f"{tr.gait.ident}_{'_'.join(map(str, tr.counts))}"
    return {
        "jac_g": ca.Function(f"jac_g_{name}", [x, p], [g, jac.summed()], ["x", "p"], ["g", "jac_g_x"]),
        "grad_f": ca.Function(f"grad_f_{name}", [x, p], [f, ca.densify(grad.summed())], ["x", "p"], ["f", "grad_f_x"]),
        "hess_lag": ca.Function(f"hess_lag_{name}", [x, p, lam_f, lam_g], [hess.summed()],
                                ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
    }
