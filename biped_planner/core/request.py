"""Plan requests: typed, with units, validated before any solve."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .config import PROFILES, PlannerParams, default_config_dir
from .errors import InvalidRequestError, PlannerError, UnreachableRequestError
from .gaits import GAIT_TYPES

GUESS_TYPES = ("default", "random")
# Constraint profiles (config.PROFILES): a request may name those planner.yaml defines.


@dataclass(frozen=True)
class PlanRequest:
    """What to plan. None for weight / clearance means the configured default."""

    gait_type: str
    speed_m_s: float
    step_length_m: float
    weight: float | None = None
    clearance_height_m: float | None = None
    guess: str = "default"
    seed: int = 0
    profile: str | None = None  # None = the configured default profile
    # A walk's transient step (gait_type "GAIT/KIND", gaits.make_gait): where the swing heel lands ahead of the
    # support heel (m; None = step_length_m) and the boundary states (q, qd; None = standing).
    landing_m: float | None = None
    start_state: tuple[float, ...] | None = None
    end_state: tuple[float, ...] | None = None

    @property
    def step_period_s(self) -> float:
        """T = step_length / speed (s)."""
        return self.step_length_m / self.speed_m_s

    @property
    def base_gait(self) -> str:
        """two_phase / three_phase, whatever the step kind."""
        return self.gait_type.split("/")[0]

    @property
    def step_kind(self) -> str:
        """periodic, or a walk's initiation / transition / termination."""
        return self.gait_type.partition("/")[2] or "periodic"

    @property
    def landing_distance_m(self) -> float:
        """Where the swing heel lands ahead of the support heel (m)."""
        return self.step_length_m if self.landing_m is None else self.landing_m


def _finite(field: str, value: object) -> float:
    if isinstance(value, bool):
        raise InvalidRequestError(field, f"must be a number, got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise InvalidRequestError(field, f"must be a number, got {value!r}") from None
    if math.isnan(v):
        raise InvalidRequestError(field, "is NaN")
    if math.isinf(v):
        raise InvalidRequestError(field, "is infinite")
    return v


def _within(field: str, value: float, bounds: tuple[float, float], unit: str,
            why: Callable[[], str] = lambda: "") -> None:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise UnreachableRequestError(
            field, f"{value:g} {unit} is outside what this robot can reach [{lo:g}, {hi:g}] {unit}{why()}")


@functools.lru_cache(maxsize=4)
def _packaged_reachable(path: str) -> dict:
    """The `reachable:` section of a planner.yaml (read once)."""
    import yaml

    try:
        return dict(yaml.safe_load(open(path).read()).get("reachable") or {})
    except (OSError, ValueError, AttributeError):
        return {}


def _map_points(params: PlannerParams, gait_type: str, profile: str, table_name: str) -> list:
    """Rows of one of planner.yaml reachable's per-profile point tables (refused_by_profile, fallback_by_profile)
    for a gait: from the params' own copy when the configuration carries one (reachable_refused,
    reachable_fallback), else from the packaged planner.yaml when its region rows are these parameters' (so another
    planner.yaml never cites a foreign map)."""
    table = getattr(params, "reachable_" + table_name.split("_by_profile")[0], None)
    if table is None:
        reachable = _packaged_reachable(str(default_config_dir() / "planner.yaml"))
        rows = (reachable.get("region_by_profile") or {}).get(profile, {}).get(gait_type) or \
            (reachable.get("region") or {}).get(gait_type) or []
        if [tuple(float(v) for v in r) for r in rows] != [tuple(r) for r in params.region(gait_type, profile)]:
            return []
        table = reachable.get(table_name) or {}
    return list((table.get(profile) or {}).get(gait_type, ()))


def refused_points(params: PlannerParams, gait_type: str, profile: str) -> tuple[tuple[float, float, str], ...]:
    """The continuation map's refused points of a gait and profile, [step length (m), speed (m/s), binding
    constraint family] (planner.yaml reachable.refused_by_profile, docs/feasibility.md)."""
    return tuple((float(r[0]), float(r[1]), str(r[2]))
                 for r in _map_points(params, gait_type, profile, "refused_by_profile"))


def fallback_points(params: PlannerParams, gait_type: str, profile: str) -> tuple[tuple[float, float, float], ...]:
    """The continuation map's points of a gait and profile verified only at a fallback objective weight, [step
    length (m), speed (m/s), weight] (planner.yaml reachable.fallback_by_profile, docs/feasibility.md)."""
    return tuple((float(r[0]), float(r[1]), float(r[2]))
                 for r in _map_points(params, gait_type, profile, "fallback_by_profile"))


def binding_note(params: PlannerParams, gait_type: str, profile: str, step_length_m: float, speed_m_s: float) -> str:
    """"; the map refuses ... there: <binding constraint>" for the refused map point nearest (log speed, log
    step length) to a request, or "" when the map names none."""
    points = refused_points(params, gait_type, profile)
    if not points or step_length_m <= 0 or speed_m_s <= 0:
        return ""
    s, v, family = min(points, key=lambda p: math.hypot(math.log(p[0] / step_length_m), math.log(p[1] / speed_m_s)))
    return (f"; the nearest point the continuation map refuses, {v:g} m/s x {s:g} m, is bound by the {family} "
            "(docs/feasibility.md)")


def region_speed_span(params: PlannerParams, gait_type: str, step_length_m: float,
                      profile: str | None = None) -> tuple[float, float] | None:
    """Speeds (m/s) of the measured reachable region at a step length in a profile (linear between measured step
    lengths); None outside its step lengths. No region configured: the whole speed range."""
    rows = params.region(gait_type, profile)
    if not rows:
        return params.reachable_speed_m_s
    steps = [r[0] for r in rows]
    if not steps[0] - 1e-9 <= step_length_m <= steps[-1] + 1e-9:
        return None
    return (float(np.interp(step_length_m, steps, [r[1] for r in rows])),
            float(np.interp(step_length_m, steps, [r[2] for r in rows])))


def validate_request(request: PlanRequest, params: PlannerParams, check_reachable: bool = True) -> PlanRequest:
    """Check every field; return the request with defaults filled in. Raises InvalidRequestError, and
    UnreachableRequestError outside the reachable region (unless check_reachable is False: studies)."""
    if isinstance(request.gait_type, str) and "/" in request.gait_type:
        return _validate_transient(request, params)
    if not isinstance(request.gait_type, str) or request.gait_type not in GAIT_TYPES:
        shown = repr(request.gait_type)
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        raise InvalidRequestError("gait_type", f"unknown gait type {shown}; expected one of {GAIT_TYPES}")
    speed = _finite("speed_m_s", request.speed_m_s)
    step = _finite("step_length_m", request.step_length_m)
    if speed <= 0.0:
        raise InvalidRequestError("speed_m_s", f"must be positive, got {speed:g} m/s")
    if step <= 0.0:
        raise InvalidRequestError("step_length_m", f"must be positive, got {step:g} m")
    weight = params.weight if request.weight is None else _finite("weight", request.weight)
    if not 0.0 <= weight <= 1.0:
        raise InvalidRequestError("weight", f"must lie in [0, 1], got {weight:g}")
    clearance = (params.clearance_height_m if request.clearance_height_m is None
                 else _finite("clearance_height_m", request.clearance_height_m))
    if clearance < 0.0:
        raise InvalidRequestError("clearance_height_m", f"must not be negative, got {clearance:g} m")
    if request.guess not in GUESS_TYPES:
        raise InvalidRequestError("guess", f"unknown initial guess {request.guess!r}; expected {GUESS_TYPES}")
    profile = params.default_profile if request.profile in (None, "") else request.profile
    known = tuple(p for p in PROFILES if p in params.profile_names)
    if profile not in known:
        shown = repr(profile) if len(repr(profile)) <= 40 else repr(profile)[:37] + "..."
        raise InvalidRequestError("profile", f"unknown profile {shown}; expected one of {known}")
    if isinstance(request.seed, bool) or not isinstance(request.seed, int) or request.seed < 0:
        raise InvalidRequestError("seed", f"must be a non-negative integer, got {request.seed!r}")
    if check_reachable:
        why = functools.partial(binding_note, params, request.gait_type, profile, step, speed)
        _within("step_length_m", step, params.reachable_step_length_m, "m", why)
        _within("speed_m_s", speed, params.reachable_speed_m_s, "m/s", why)
        _within("step_period_s (step_length / speed)", step / speed, params.reachable_step_period_s, "s", why)
        _within("clearance_height_m", clearance, params.reachable_clearance_height_m, "m")
        span = region_speed_span(params, request.gait_type, step, profile)
        if span is None or not span[0] - 1e-9 <= speed <= span[1] + 1e-9:
            rows = params.region(request.gait_type, profile)
            where = (f"at {step:g} m it covers {span[0]:.3f}-{span[1]:.3f} m/s" if span else
                     f"its step lengths are {rows[0][0]:g}-{rows[-1][0]:g} m")
            source = (f"the {profile} profile's region, planner.yaml reachable.region_by_profile, docs/library.md"
                      if request.gait_type in params.reachable_profile_regions.get(profile, {}) else
                      "planner.yaml reachable.region, docs/feasibility.md")
            raise UnreachableRequestError(
                "speed_m_s" if span else "step_length_m",
                f"{speed:g} m/s at step length {step:g} m is outside the measured reachable region of "
                f"{request.gait_type} ({source}): {where}{why()}")
    return replace(request, speed_m_s=speed, step_length_m=step, weight=weight,
                   clearance_height_m=clearance, profile=profile)


def random_requests(params: PlannerParams, gait: str, n: int, speeds: tuple[float, float],
                    steps: tuple[float, float], seed: int) -> list[PlanRequest]:
    """n requests log-uniform in the box, inside the reachable region (seeded; rejection sampling)."""
    rng = np.random.default_rng(seed)
    low, high = np.log([speeds[0], steps[0]]), np.log([speeds[1], steps[1]])
    out: list[PlanRequest] = []
    while len(out) < n:
        v, s = np.exp(rng.uniform(low, high))
        request = PlanRequest(gait, round(float(v), 4), round(float(s), 4))
        try:
            validate_request(request, params)
        except PlannerError:
            continue
        out.append(request)
    return out


def _validate_transient(request: PlanRequest, params: PlannerParams) -> PlanRequest:
    """A walk's transient step (built by core.walk, not by users): its periodic fields checked as a periodic
    request's (outside the region too), its kind and boundary states as the kind needs them."""
    base = validate_request(replace(request, gait_type=request.base_gait, landing_m=None, start_state=None,
                                    end_state=None), params, check_reachable=False)
    kind = request.step_kind
    if kind not in ("initiation", "transition", "termination"):
        raise InvalidRequestError("gait_type", f"unknown step kind {kind!r} in {request.gait_type!r}")
    needs = {"initiation": (False, True), "transition": (True, True), "termination": (True, False)}[kind]
    for name, state, needed in (("start_state", request.start_state, needs[0]),
                                ("end_state", request.end_state, needs[1])):
        if needed and (state is None or len(state) != 14 or not all(math.isfinite(v) for v in state)):
            raise InvalidRequestError(name, f"a {kind} step needs 14 finite values (q, qd), got {state!r}")
        if not needed and state is not None:
            raise InvalidRequestError(name, f"a {kind} step stands at this end; no state is given")
    landing = _finite("landing_m", request.landing_distance_m)
    if not 0.0 <= landing <= 2 * base.step_length_m:
        raise InvalidRequestError("landing_m", f"must lie in [0, 2 step lengths], got {landing:g} m")
    return replace(base, gait_type=request.gait_type, landing_m=landing,
                   start_state=None if request.start_state is None else tuple(map(float, request.start_state)),
                   end_state=None if request.end_state is None else tuple(map(float, request.end_state)))
