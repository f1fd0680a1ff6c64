"""Shared fixtures: the default parameter sets and a seeded random generator."""

import numpy as np
import pytest

from pbsm import params


@pytest.fixture(scope="session")
def man():
    return params.load_manipulator()


@pytest.fixture(scope="session")
def ctl():
    return params.load_controllers()


@pytest.fixture(scope="session")
def exp():
    return params.load_experiments()


@pytest.fixture
def rng():
    return np.random.default_rng(20070410)
