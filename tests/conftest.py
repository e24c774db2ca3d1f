"""Shared fixtures: one Planner per test session (NLPs are built once), paper-case plans per gait."""

from __future__ import annotations

import pytest

from biped_planner.core.config import load_planner, load_robot
from biped_planner.core.model import BipedModel


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture(scope="session")
def params():
    return load_planner()


@pytest.fixture(scope="session")
def model(robot):
    return BipedModel(robot)


@pytest.fixture(scope="session")
def planner():
    """The default planner, its solves capped at 60 s (a refusal by time-out is a typed answer too)."""
    from biped_planner.core.planner import Planner

    return Planner(ipopt_options={"ipopt.max_wall_time": 60.0})


@pytest.fixture(scope="session")
def library_periodic(planner):
    """A walk's periodic steps the node's way, through the shipped gait library: request -> (plan, answer path)."""
    from biped_planner.core.answer import plan_with_library
    from biped_planner.core.library.lookup import load_library

    library = load_library("default", planner.robot, planner.params).library

    def periodic(request):
        found = plan_with_library(planner, library, request)
        return found.plan, found.answer_path

    return periodic


@pytest.fixture(scope="session")
def paper_plans(planner, params):
    """Both gaits of the paper case (step 0.4095 m, 0.5119 m/s) from the default guess, the paper's NLP (the
    paper profile; the default profile's plans are tested in test_planner.py and through the node)."""
    from biped_planner.core.request import PlanRequest

    return {
        gait: planner.plan(PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m, profile="paper"))
        for gait in ("two_phase", "three_phase")
    }


@pytest.fixture(scope="session")
def shipped_library():
    """The gait library shipped with the package (skips when there is none)."""
    from biped_planner.core.library.lookup import GaitLibrary
    from biped_planner.core.library.store import default_library_dir

    path = default_library_dir()
    if path is None:
        pytest.skip("no shipped gait library")
    return GaitLibrary.load(path)


# The longest test files first (their wall time in a full run here, largest first): pytest-xdist's loadfile hands
# files out in this order, so the last file to start is a short one and neither worker idles at the end.
LONGEST_FILES = ("test_reliability.py", "test_library.py", "test_region.py", "test_simulate.py", "test_bench.py",
                 "test_walk_node.py", "test_node.py", "test_gate.py", "test_walk_continued.py", "test_walk.py",
                 "test_walk_pieces.py", "test_derivatives.py", "test_sensitivity.py", "test_continuation.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's tests keep their order
