"""Closed-loop re-simulation: MuJoCo plant (or PyBullet's, sim/bullet.py), joint PD + feed-forward servo, fall
detection."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..core.config import RobotParams, load_planner, load_robot
from .mjcf import BASE_JOINTS, FOOT_POINTS, LEGS, ContactParams, ServoGains, make_mjcf
from .reference import Reference

STOP_COMPLETED = "completed"
STOP_REASONS = {
    STOP_COMPLETED: "walked every planned step",
    "hip_low": "hip fell below the height bound",
    "torso_pitch": "torso pitch left its bound",
    "body_contact": "a link other than a foot touched the ground",
    "off_track": "the hip left the planned path by more than the bound",
}


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings; units in the names. Defaults are the documented ones of `simulate`."""

    kp_n_m_rad: float = 400.0
    kd_n_m_s_rad: float | None = None  # None: 2 sqrt(kd_inertia_kg_m2 kp)
    kd_inertia_kg_m2: float = 0.1  # the inertia kd critically damps at kp: 0.1 is the choice
    num_steps: int = 10
    rate_hz: float = 100.0  # trajectory sample rate (the node's default)
    timestep_s: float = 0.0005
    torso_mass_scale: float = 1.0  # model error: the simulated torso's mass and inertia / Table 1
    sphere_radius_m: float = 0.002
    contact_time_constant_s: float = 0.004  # MuJoCo solref[0], critically damped
    friction_coefficient: float | None = None  # None: planner.yaml
    fall_hip_fraction: float = 0.8  # fall when the hip is below this fraction of the planned minimum
    fall_torso_pitch_rad: float = 0.5  # fall when |torso pitch - planned| exceeds this
    fall_path_error_m: float = 0.2  # off track when |hip - planned hip| exceeds this
    first_support_leg: str = "left"
    engine: str = "mujoco"  # ENGINES: the plant simulated (sim/bullet.py for "pybullet")

    @property
    def kd(self) -> float:
        """Derivative gain (N m s/rad)."""
        if self.kd_n_m_s_rad is not None:
            return self.kd_n_m_s_rad
        return 2.0 * math.sqrt(self.kd_inertia_kg_m2 * self.kp_n_m_rad)


@dataclass
class SimRun:
    """One simulated run, recorded at every physics step until the stop."""

    reference: Reference
    config: SimConfig
    t: np.ndarray  # (n,) s
    qpos: np.ndarray  # (n, 9): base x, z, pitch, then the six joints (left hip, knee, ankle, right ...)
    qvel: np.ndarray  # (n, 9)
    torque: np.ndarray  # (n, 6) N m applied (after the effort limit)
    feed_forward: np.ndarray  # (n, 6) N m
    q_ref: np.ndarray  # (n, 6) rad
    qd_ref: np.ndarray  # (n, 6) rad/s
    foot_force: np.ndarray  # (n, 2, 2) N: [left, right] x [fx, fz], ground on foot
    cop_x: np.ndarray  # (n,) m, centre of pressure of all foot contacts (nan without load)
    foot_points: np.ndarray  # (n, 2, 2, 2): [left, right] x [heel, toe] x [x, z] (m)
    foot_pitch: np.ndarray  # (n, 2) rad about +y (positive = toe down)
    snapshots: np.ndarray  # (k, 11, 2) stick points at the reference rate (see STICK_POINTS)
    snapshot_t: np.ndarray  # (k,) s
    stop_reason: str
    t_stop_s: float
    steps_walked: int
    extra: dict = field(default_factory=dict)

    @property
    def fell(self) -> bool:
        return self.stop_reason != STOP_COMPLETED


ENGINES = ("mujoco", "pybullet")

STICK_POINTS = ("torso_top", "hip", "left_knee", "left_ankle", "left_heel", "left_toe",
                "right_knee", "right_ankle", "right_heel", "right_toe", "hip")


class Plant:
    """The MuJoCo model and data of one configuration, with named indices; the interface the runners use (qpos,
    qvel, step, applied_torque, contact_forces, body_contact, foot_points, set_push ...) is shared with
    sim.bullet.BulletPlant."""

    engine = "mujoco"

    def __init__(self, config: SimConfig, robot: RobotParams | None = None) -> None:
        self.robot = robot or load_robot()
        mu = config.friction_coefficient or load_planner().friction_coefficient
        contact = ContactParams(mu, config.sphere_radius_m, (config.contact_time_constant_s, 1.0))
        self.xml = make_mjcf(self.robot, contact, ServoGains(config.kp_n_m_rad, config.kd),
                             config.timestep_s, config.torso_mass_scale)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        name2id = mujoco.mj_name2id
        obj = mujoco.mjtObj
        self.foot_geoms = {name2id(self.model, obj.mjOBJ_GEOM, f"{leg}_{p}_contact"): (i, j)
                           for i, leg in enumerate(LEGS) for j, p in enumerate(FOOT_POINTS)}
        self.floor = name2id(self.model, obj.mjOBJ_GEOM, "floor")
        self.torso = name2id(self.model, obj.mjOBJ_BODY, "torso")
        self.foot_sites = np.array([[name2id(self.model, obj.mjOBJ_SITE, f"{leg}_{p}") for p in FOOT_POINTS]
                                    for leg in LEGS])
        self.foot_bodies = [name2id(self.model, obj.mjOBJ_BODY, f"{leg}_foot") for leg in LEGS]
        self._stick = [("site", name2id(self.model, obj.mjOBJ_SITE, "torso_top")),
                       ("body", name2id(self.model, obj.mjOBJ_BODY, "torso"))]
        for leg in LEGS:
            self._stick += [("body", name2id(self.model, obj.mjOBJ_BODY, f"{leg}_tibia")),
                            ("body", name2id(self.model, obj.mjOBJ_BODY, f"{leg}_foot"))]
            self._stick += [("site", int(s)) for s in self.foot_sites[LEGS.index(leg)]]
        self._stick.append(("body", name2id(self.model, obj.mjOBJ_BODY, "torso")))
        assert self.model.nq == len(BASE_JOINTS) + 6

    def set_state(self, hip_xz: np.ndarray, torso_pitch: float, joints: np.ndarray,
                  base_velocity: np.ndarray | None, joint_velocities: np.ndarray) -> None:
        """Set qpos/qvel; base_velocity None: the one that holds the support foot still (see below)."""
        d = self.data
        d.qpos[:] = np.concatenate([hip_xz, [torso_pitch], joints])
        d.qvel[:] = np.concatenate([np.zeros(3) if base_velocity is None else base_velocity, joint_velocities])
        mujoco.mj_forward(self.model, d)

    @property
    def qpos(self) -> np.ndarray:
        """Base x, z, pitch, then the six joints (rad, m)."""
        return self.data.qpos

    @property
    def qvel(self) -> np.ndarray:
        return self.data.qvel

    def set_base_velocity(self, v: np.ndarray) -> None:
        """The base rates (x, z, pitch), the joints' kept."""
        self.data.qvel[:3] = v
        mujoco.mj_forward(self.model, self.data)

    def step(self, ctrl: np.ndarray) -> None:
        """One physics step with the actuators' ctrl (servo_command)."""
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data)

    def applied_torque(self) -> np.ndarray:
        """The actuator torques of the last step (N m, after the effort limit)."""
        return self.data.actuator_force.copy()

    def set_push(self, force_x: float) -> None:
        """A horizontal force on the torso (N) from now on (0: none)."""
        self.data.xfrc_applied[self.torso, :] = 0.0
        self.data.xfrc_applied[self.torso, 0] = force_x

    def set_cone(self, cone: str) -> None:
        """MuJoCo's friction cone: "pyramidal" (the default) or "elliptic"."""
        if cone == "elliptic":
            self.model.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC

    def foot_points(self) -> np.ndarray:
        """(2, 2, 2): [left, right] x [heel, toe] x [x, z] (m)."""
        return self.data.site_xpos[self.foot_sites.ravel()][:, [0, 2]].reshape(2, 2, 2)

    def body_contact(self) -> bool:
        """Whether a link other than a foot touches the floor (as contact_forces reports, without the forces)."""
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g2 if g1 == self.floor else g1) not in self.foot_geoms:
                return True
        return False

    def base_velocity_holding(self, leg: str) -> np.ndarray:
        """Base (x, z, pitch) rates that keep `leg`'s foot at rest given the joint rates (heel and angle)."""
        m, d = self.model, self.data
        i = LEGS.index(leg)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, int(self.foot_sites[i, 0]))
        jac = np.vstack([jacp[[0, 2]], jacr[[1]]])  # heel x, heel z, foot pitch rate
        return np.linalg.solve(jac[:, :3], -jac[:, 3:] @ d.qvel[3:])

    def contact_forces(self) -> tuple[np.ndarray, float, bool]:
        """Per foot [fx, fz] (ground on foot), the CoP x of all foot contacts, and whether a link touches."""
        m, d = self.model, self.data
        force = np.zeros((2, 2))
        moment, normal, body_contact = 0.0, 0.0, False
        f6 = np.zeros(6)
        for k in range(d.ncon):
            c = d.contact[k]
            g1, g2 = int(c.geom1), int(c.geom2)
            foot = self.foot_geoms.get(g2 if g1 == self.floor else g1)
            if foot is None:
                body_contact = True
                continue
            mujoco.mj_contactForce(m, d, k, f6)
            world = c.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2
            if g2 == self.floor:
                world = -world
            force[foot[0]] += world[[0, 2]]
            moment += world[2] * c.pos[0]
            normal += world[2]
        return force, (moment / normal if normal > 1e-6 else math.nan), body_contact

    def stick_points(self) -> np.ndarray:
        """(11, 2) x, z of STICK_POINTS."""
        d = self.data
        return np.array([(d.site_xpos if kind == "site" else d.xpos)[i][[0, 2]] for kind, i in self._stick])

    def foot_pitch(self) -> np.ndarray:
        """Pitch of each foot about +y (rad, positive = toe down): base pitch + hip + knee + ankle."""
        q = self.data.qpos
        return np.array([q[2] + q[3:6].sum(), q[2] + q[6:9].sum()])


def make_plant(config: SimConfig, robot: RobotParams | None = None):
    """The plant of config.engine: Plant (MuJoCo) or sim.bullet.BulletPlant (PyBullet)."""
    if config.engine == "mujoco":
        return Plant(config, robot)
    if config.engine == "pybullet":
        from .bullet import BulletPlant

        return BulletPlant(config, robot)
    raise ValueError(f"engine must be one of {ENGINES}, not {config.engine!r}")


def servo_command(ff: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray, config: SimConfig) -> np.ndarray:
    """The actuators' ctrl: the feed-forward plus the references scaled by the gains (the bias adds -kp q - kd qd)."""
    return ff + config.kp_n_m_rad * q_ref + config.kd * qd_ref


def servo_samples(ref: Reference, config: SimConfig, until_s: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Physics-step times from 0 to until_s (default: the reference's end) and q_ref, qd_ref, effort there,
    each (n, 6)."""
    n = int(round((ref.t[-1] if until_s is None else until_s) / config.timestep_s))
    times = np.arange(n + 1) * config.timestep_s
    q_ref, qd_ref, ff = (a.T for a in ref.interpolate(times))
    return times, q_ref, qd_ref, ff


def start_state(plant: Plant, ref: Reference) -> None:
    """Put the plant at the reference's first sample, the support foot at rest."""
    plant.set_state(ref.hip[:, 0], float(ref.torso_pitch[0]), ref.positions[:, 0], None, ref.velocities[:, 0])
    plant.set_base_velocity(plant.base_velocity_holding(ref.support_leg(0)))


def simulate_reference(ref: Reference, config: SimConfig, robot: RobotParams | None = None) -> SimRun:
    """Track `ref` with PD + feed-forward from its first sample until the end or a fall."""
    plant = make_plant(config, robot)
    start_state(plant, ref)
    times, q_ref, qd_ref, ff = servo_samples(ref, config)
    n = times.size - 1
    hip_ref = np.array([np.interp(times, ref.t, ref.hip[i]) for i in range(2)]).T
    pitch_ref = np.interp(times, ref.t, ref.torso_pitch)
    hip_floor = config.fall_hip_fraction * float(ref.hip[1].min())
    rec = {k: [] for k in ("qpos", "qvel", "torque", "force", "cop", "feet", "pitch")}
    snaps, snap_t = [], []
    snap_every = max(1, int(round((ref.t[1] - ref.t[0]) / config.timestep_s)))
    reason, last = STOP_COMPLETED, n
    for k in range(n + 1):
        rec["qpos"].append(plant.qpos.copy())
        rec["qvel"].append(plant.qvel.copy())
        rec["pitch"].append(plant.foot_pitch())
        # mj_step evaluates everything at state k, then integrates: forces and positions below are state k's
        # (PyBullet's: the step's mean contact forces, the feet after it).
        plant.step(servo_command(ff[k], q_ref[k], qd_ref[k], config))
        force, cop, body_contact = plant.contact_forces()
        rec["torque"].append(plant.applied_torque())
        rec["force"].append(force)
        rec["cop"].append(cop)
        rec["feet"].append(plant.foot_points())
        if k % snap_every == 0:
            snaps.append(plant.stick_points())
            snap_t.append(times[k])
        reason = _fall(rec["qpos"][-1], hip_ref[k], pitch_ref[k], hip_floor, body_contact, config)
        if reason != STOP_COMPLETED:
            last = k
            break
    t_stop = float(times[last])
    walked = ref.num_steps if reason == STOP_COMPLETED else int(t_stop // ref.period_s)
    sl = slice(0, last + 1)
    return SimRun(
        reference=ref, config=config, t=times[sl], qpos=np.array(rec["qpos"]), qvel=np.array(rec["qvel"]),
        torque=np.array(rec["torque"]), feed_forward=ff[sl], q_ref=q_ref[sl], qd_ref=qd_ref[sl],
        foot_force=np.array(rec["force"]), cop_x=np.array(rec["cop"]), foot_points=np.array(rec["feet"]),
        foot_pitch=np.array(rec["pitch"]), snapshots=np.array(snaps), snapshot_t=np.array(snap_t),
        stop_reason=reason, t_stop_s=t_stop, steps_walked=walked)


def _fall(qpos: np.ndarray, hip_ref: np.ndarray, pitch_ref: float, hip_floor: float, body_contact: bool,
          config: SimConfig) -> str:
    """Why the run stops now, or STOP_COMPLETED while it walks."""
    if body_contact:
        return "body_contact"
    if qpos[1] < hip_floor:
        return "hip_low"
    if abs(qpos[2] - pitch_ref) > config.fall_torso_pitch_rad:
        return "torso_pitch"
    if float(np.hypot(*(qpos[:2] - hip_ref))) > config.fall_path_error_m:
        return "off_track"
    return STOP_COMPLETED
