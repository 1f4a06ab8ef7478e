import os

import pytest

from hgadapt.examples import get_example

DATA = os.path.join(os.path.dirname(__file__), "data")


@pytest.fixture(scope="session")
def ex2():
    return get_example("example2")


@pytest.fixture(scope="session")
def ex3():
    return get_example("example3")


@pytest.fixture(scope="session")
def d2(ex2):
    return ex2.design(search=False)


@pytest.fixture(scope="session")
def d3(ex3):
    return ex3.design(search=False)
