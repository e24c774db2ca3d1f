"""The linearised step-to-step map of time-indexed tracking (joint PD + feed-forward) around a simulated walk.

The state is taken at the middle of a single support, where only the support foot touches the ground, so
the 6 joint positions and 6 joint rates fix it (the base follows from the support foot staying flat and
still). Each coordinate is perturbed in turn and the walk is simulated for one step. The joint deviations
from the reference are then read at the middle of the next single support, support leg first, so the two
legs' steps compare. Central differences give the 12 x 12 Jacobian. An eigenvalue outside the unit circle
means errors grow from step to step; a negative one means they alternate in sign (a flip, as the touchdown
timing errors do at Kp 400).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..core.solution import GaitPlan
from .mjcf import LEGS
from .reference import Reference, from_plan
from .runner import Plant, SimConfig, servo_command, servo_samples, start_state

COORDINATES = tuple(f"{side}_{j}" for side in ("support", "swing") for j in ("hip", "knee", "ankle"))
PERTURBATION_RAD = 2e-3  # joint positions; the measured eigenvalues hold for 0.5x and 2x at Kp 200, 400, 1600
PERTURBATION_RAD_S = 2e-2  # joint rates
BASE_SOLVE_TOLERANCE = 1e-12  # support-foot pose error (m, rad) when placing the base after a perturbation


@dataclass(frozen=True)
class ReturnMap:
    """Jacobian of the step-to-step map (12 x 12: joint positions then rates, support leg first)."""

    jacobian: np.ndarray
    eigenvalues: np.ndarray  # largest magnitude first
    dominant_mode: np.ndarray  # the eigenvector of eigenvalues[0] (real part), largest entry 1
    step: int  # the map goes from the middle of this step's single support to the next one's

    @property
    def spectral_radius(self) -> float:
        return float(abs(self.eigenvalues[0]))


def _support_first(joints: np.ndarray, support_leg: str) -> np.ndarray:
    """(6,) in left / right order -> support leg first (and back: the map is its own inverse)."""
    return joints if support_leg == LEGS[0] else np.r_[joints[3:], joints[:3]]


class _Walker:
    """A plant replaying a reference from a saved state, with the samples the servo needs."""

    def __init__(self, ref: Reference, config: SimConfig, until_s: float) -> None:
        self.ref, self.config = ref, config
        self.plant = Plant(config)
        _, self.q_ref, self.qd_ref, self.ff = servo_samples(ref, config, until_s)
        self.spec = mujoco.mjtState.mjSTATE_INTEGRATION

    def advance(self, k_from: int, k_to: int) -> None:
        m, d = self.plant.model, self.plant.data
        for k in range(k_from, k_to):
            d.ctrl[:] = servo_command(self.ff[k], self.q_ref[k], self.qd_ref[k], self.config)
            mujoco.mj_step(m, d)

    def save(self) -> np.ndarray:
        state = np.empty(mujoco.mj_stateSize(self.plant.model, self.spec))
        mujoco.mj_getState(self.plant.model, self.plant.data, state, self.spec)
        return state

    def restore(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.plant.model, self.plant.data, state, self.spec)
        mujoco.mj_forward(self.plant.model, self.plant.data)

    def deviation(self, k: int, support_leg: str) -> np.ndarray:
        d = self.plant.data
        return np.r_[_support_first(d.qpos[3:] - self.q_ref[k], support_leg),
                     _support_first(d.qvel[3:] - self.qd_ref[k], support_leg)]

    def perturb(self, delta: np.ndarray, support_leg: str) -> None:
        """Add delta (support leg first) to the joints; move the base so the support foot keeps its pose."""
        plant = self.plant
        m, d = plant.model, plant.data
        site = int(plant.foot_sites[LEGS.index(support_leg), 0])

        def foot_pose() -> np.ndarray:
            return np.r_[d.site_xpos[site][[0, 2]], plant.foot_pitch()[LEGS.index(support_leg)]]

        target = foot_pose()
        d.qpos[3:] += _support_first(delta[:6], support_leg)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(20):  # Newton on the base (x, z, pitch): converges in 2-3 iterations
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            error = foot_pose() - target
            if np.abs(error).max() < BASE_SOLVE_TOLERANCE:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            d.qpos[:3] -= np.linalg.solve(np.vstack([jacp[[0, 2]], jacr[[1]]])[:, :3], error)
        d.qvel[3:] += _support_first(delta[6:], support_leg)
        mujoco.mj_forward(m, d)
        d.qvel[:3] = plant.base_velocity_holding(support_leg)
        mujoco.mj_forward(m, d)


def plan_return_map(plan: GaitPlan, config: SimConfig | None = None, step: int = 2,
                    perturbation_scale: float = 1.0) -> ReturnMap:
    """step_return_map of a plan's multi-step trajectory (step + 2 steps of it)."""
    config = config or SimConfig()
    return step_return_map(from_plan(plan, step + 2, config.rate_hz, config.first_support_leg), config, step,
                           perturbation_scale)


def step_return_map(ref: Reference, config: SimConfig, step: int = 2, perturbation_scale: float = 1.0) -> ReturnMap:
    """The linearised map from the middle of step `step`'s single support to the next step's; the
    perturbations are PERTURBATION_RAD and PERTURBATION_RAD_S times perturbation_scale."""
    if not 0 <= step <= ref.num_steps - 2:
        raise ValueError(f"the map needs steps {step} and {step + 1} in the reference, which has {ref.num_steps}")
    mid = 0.5 * ref.ssp_duration_s
    t1 = (step + 1) * ref.period_s + mid
    walker = _Walker(ref, config, t1)  # the servo's samples up to the map's end only
    start_state(walker.plant, ref)
    k0 = int(round((step * ref.period_s + mid) / config.timestep_s))
    k1 = int(round(t1 / config.timestep_s))
    walker.advance(0, k0)
    saved = walker.save()
    leg, next_leg = ref.support_leg(step), ref.support_leg(step + 1)

    def one_step(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        walker.restore(saved)
        walker.perturb(delta, leg)
        before = walker.deviation(k0, leg)
        walker.advance(k0, k1)
        return before, walker.deviation(k1, next_leg)

    size = perturbation_scale * np.r_[np.full(6, PERTURBATION_RAD), np.full(6, PERTURBATION_RAD_S)]
    jacobian = np.zeros((12, 12))
    for i in range(12):
        delta = np.zeros(12)
        delta[i] = size[i]
        before_plus, after_plus = one_step(delta)
        before_minus, after_minus = one_step(-delta)
        jacobian[:, i] = (after_plus - after_minus) / (before_plus[i] - before_minus[i])
    values, vectors = np.linalg.eig(jacobian)
    order = np.argsort(-np.abs(values))
    mode = np.real(vectors[:, order[0]])
    return ReturnMap(jacobian, values[order], mode / mode[np.argmax(np.abs(mode))], step)


def format_return_map(result: ReturnMap) -> str:
    """The largest multipliers and the dominant mode, one line each."""
    values = ", ".join(f"{v.real:+.3f}{v.imag:+.3f}j" if abs(v.imag) > 1e-9 else f"{v.real:+.3f}"
                       for v in result.eigenvalues[:4])
    mode = " ".join(f"{n} {result.dominant_mode[i]:+.2f}/{result.dominant_mode[6 + i]:+.2f}"
                    for i, n in enumerate(COORDINATES))
    return (f"step-to-step multipliers (largest first): {values}; spectral radius {result.spectral_radius:.3f}"
            f" ({'errors grow' if result.spectral_radius > 1 else 'errors die out'})\n"
            f"dominant mode (position / rate): {mode}")
