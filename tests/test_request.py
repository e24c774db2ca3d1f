"""Bad requests raise typed errors naming the field, before any NLP is built or solved."""

from __future__ import annotations

import math
import time

import pytest

from biped_planner.core.errors import InvalidRequestError, UnreachableRequestError
from biped_planner.core.request import PlanRequest, validate_request

GOOD = {"gait_type": "three_phase", "speed_m_s": 0.5119, "step_length_m": 0.4095}


@pytest.mark.parametrize(("change", "field", "error"), [
    ({"speed_m_s": math.nan}, "speed_m_s", InvalidRequestError),
    ({"speed_m_s": math.inf}, "speed_m_s", InvalidRequestError),
    ({"speed_m_s": -math.inf}, "speed_m_s", InvalidRequestError),
    ({"speed_m_s": 0.0}, "speed_m_s", InvalidRequestError),
    ({"speed_m_s": -0.5}, "speed_m_s", InvalidRequestError),
    ({"speed_m_s": 1e308}, "speed_m_s", UnreachableRequestError),
    ({"speed_m_s": "fast"}, "speed_m_s", InvalidRequestError),
    ({"step_length_m": math.nan}, "step_length_m", InvalidRequestError),
    ({"step_length_m": -0.4}, "step_length_m", InvalidRequestError),
    ({"step_length_m": 0.0}, "step_length_m", InvalidRequestError),
    ({"step_length_m": 3.0}, "step_length_m", UnreachableRequestError),
    ({"step_length_m": 0.05}, "step_length_m", UnreachableRequestError),
    ({"speed_m_s": 0.15, "step_length_m": 0.65}, "step_period_s (step_length / speed)", UnreachableRequestError),
    ({"gait_type": "running"}, "gait_type", InvalidRequestError),
    ({"gait_type": ""}, "gait_type", InvalidRequestError),
    ({"gait_type": "two_phase\x00"}, "gait_type", InvalidRequestError),
    ({"gait_type": None}, "gait_type", InvalidRequestError),
    ({"weight": 1.5}, "weight", InvalidRequestError),
    ({"weight": -0.1}, "weight", InvalidRequestError),
    ({"weight": math.nan}, "weight", InvalidRequestError),
    ({"clearance_height_m": -0.01}, "clearance_height_m", InvalidRequestError),
    ({"clearance_height_m": 0.6}, "clearance_height_m", UnreachableRequestError),
    ({"guess": "magic"}, "guess", InvalidRequestError),
    ({"seed": -1}, "seed", InvalidRequestError),
])
def test_bad_request_raises_typed_error_naming_the_field(params, change, field, error):
    t0 = time.perf_counter()
    with pytest.raises(error) as info:
        validate_request(PlanRequest(**{**GOOD, **change}), params)
    assert time.perf_counter() - t0 < 1.0  # "well under a second" (issue 2); it takes microseconds
    assert info.value.field == field
    assert field.split(" ")[0] in str(info.value)


def test_good_request_gets_defaults(params):
    req = validate_request(PlanRequest(**GOOD), params)
    assert req.weight == params.weight and req.clearance_height_m == params.clearance_height_m
    assert req.step_period_s == pytest.approx(0.8, abs=1e-3)


def test_planner_rejects_bad_request_without_building(params):
    from biped_planner.core.planner import Planner

    planner = Planner(params=params)
    t0 = time.perf_counter()
    with pytest.raises(InvalidRequestError):
        planner.plan(PlanRequest(**{**GOOD, "speed_m_s": math.nan}))
    assert time.perf_counter() - t0 < 0.5
    assert planner._solvers == {}  # nothing was built for it


def test_the_measured_region_need_not_be_a_box(params):
    """reachable.region: per step length a span of speeds, linear in between; outside it is UNREACHABLE."""
    from dataclasses import replace

    p = replace(params, reachable_region={"two_phase": ((0.3, 0.3, 0.6), (0.5, 0.4, 0.9))},
                reachable_profile_regions={})
    assert validate_request(PlanRequest("two_phase", 0.5, 0.4), p).speed_m_s == 0.5
    with pytest.raises(UnreachableRequestError, match="0.350-0.750 m/s") as exc:
        validate_request(PlanRequest("two_phase", 0.3, 0.4), p)
    assert exc.value.field == "speed_m_s"
    with pytest.raises(UnreachableRequestError, match="step lengths are 0.3-0.5 m") as exc:
        validate_request(PlanRequest("two_phase", 0.5, 0.25), p)
    assert exc.value.field == "step_length_m"
    # A gait without a measured region keeps the box.
    assert validate_request(PlanRequest("three_phase", 0.3, 0.4), p).gait_type == "three_phase"


def test_a_profile_that_reaches_less_has_its_own_region(params, tmp_path):
    """reachable.region_by_profile: each profile's requests are judged by its own measured rows (its continuation
    map), not by reachable.region; the robust profile (paper + landing cone) reaches less; a region for no
    profile is refused."""
    import yaml

    from biped_planner.core.config import ConfigError, default_config_dir, load_planner

    fast = PlanRequest("two_phase", 1.2, 0.2214)  # inside the paper rows, beyond the robust ones
    assert validate_request(replace_profile(fast, "paper"), params).profile == "paper"
    with pytest.raises(UnreachableRequestError, match="robust profile's region") as exc:
        validate_request(replace_profile(fast, "robust"), params)
    assert exc.value.field == "speed_m_s"
    d = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())
    for profile in ("paper", "robust"):
        rows = [tuple(r) for r in d["reachable"]["region_by_profile"][profile]["two_phase"]]
        assert list(params.region("two_phase", profile)) == rows != list(params.reachable_region["two_phase"])
    d["reachable"]["region_by_profile"]["sturdy"] = d["reachable"]["region_by_profile"]["robust"]
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="region_by_profile.sturdy"):
        load_planner(tmp_path / "bad.yaml")


def replace_profile(request: PlanRequest, profile: str) -> PlanRequest:
    from dataclasses import replace

    return replace(request, profile=profile)
