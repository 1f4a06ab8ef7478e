import os

import pytest

from hgadapt.examples import get_example

DATA = os.path.join(os.path.dirname(__file__), "data")

# The integration tier: test files that build FMUs, compile C, design every catalogue target or
# start processes.  The rest (the mathematics, the paper's claims, bad input to the library) is the
# fast tier (under 30 s):
# pytest -m "not integration".  A slow test in a fast file carries @pytest.mark.integration itself.
INTEGRATION = {"test_fmu_built.py", "test_fmu_slaves.py", "test_master_prepared.py", "test_cosim.py",
               "test_sweep.py", "test_cli.py", "test_limits.py", "test_native_fmu.py", "test_native_loop.py",
               "test_native_controller.py", "test_docs.py", "test_cli_contract.py", "test_fmu_contract.py",
               "test_dask_contract.py", "test_sweep_third_party.py", "test_user_reference.py",
               "test_doc_numbers.py", "test_python_fmu_status.py", "test_native_fuzz.py", "test_native_fuzz3.py",
               "test_native_robust.py", "test_check.py", "test_fmi3.py", "test_master_loops.py", "test_real_flags.py",
               "test_ssp.py", "test_sweep_reuse.py", "test_dask_shipping.py"}


def pytest_ignore_collect(collection_path, config):
    # The fast tier does not import (and have pytest rewrite) the integration files only to deselect
    # every test in them: the same tests run, collection costs a third.
    if " ".join((config.option.markexpr or "").split()) == "not integration" and collection_path.name in INTEGRATION:
        return True
    return None


def pytest_collection_modifyitems(config, items):
    for item in items:
        if os.path.basename(str(item.fspath)) in INTEGRATION:
            item.add_marker(pytest.mark.integration)


# ------------------------------------------------------------------ background work
# The limits reports of tests/test_limits.py (limits_targets.py) take about two minutes of CPU.  In a
# suite run in one process the second core of a 2-core machine is free: the reports start there
# (two spawned processes) as soon as collection shows a test that needs them, and the tests that
# come first run meanwhile.  Under pytest-xdist (-n; every worker collects every test) they start
# when the worker that runs test_limits.py first asks for them.
_BACKGROUND = {}


def pytest_collection_finish(session):
    if os.environ.get("PYTEST_XDIST_WORKER") or session.config.option.collectonly or not any(
            "reports" in getattr(item, "fixturenames", ()) and os.path.basename(str(item.fspath)) == "test_limits.py"
            for item in session.items):
        return
    _start_limits()


def _start_limits():
    """The limits reports, started in two spawned processes (results as multiprocessing AsyncResults)."""
    import multiprocessing

    import limits_targets
    pool = multiprocessing.get_context("spawn").Pool(2)
    _BACKGROUND["pool"] = pool
    _BACKGROUND["limits"] = [pool.apply_async(limits_targets.report, (name,)) for name in limits_targets.TARGETS]
    return _BACKGROUND["limits"]


def limits_reports():
    """name -> ``hgadapt limits`` report of every target of limits_targets (waits for the background run,
    started here when the session did not start it)."""
    futures = _BACKGROUND.get("limits") or _start_limits()
    return dict(f.get() for f in futures)


def pytest_sessionfinish(session, exitstatus):
    # A session that ends before the limits tests (-x, Ctrl-C, -k) does not wait for the reports.
    pool = _BACKGROUND.pop("pool", None)
    if pool is not None:
        pool.terminate()
        pool.join()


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


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
USER_DESIGN = os.path.join(REPO, "examples", "my_plant.py")
TARGETS = {"example1": "example1", "example2": "example2", "example3": "example3", "pendulum": USER_DESIGN}


@pytest.fixture(scope="session")
def prepared():
    """Each target designed once: name -> hgadapt.staging.Prepared."""
    from hgadapt.staging import Prepared
    return {key: Prepared(target) for key, target in TARGETS.items()}


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """Every FMU `hgadapt build --runtime python` writes for the three examples and the worked user design.

    name -> {kind: path}; built once per test session into a temporary folder.
    """
    from hgadapt.build import build
    out = tmp_path_factory.mktemp("fmus")
    results = build(list(TARGETS.values()), str(out), runtime="python")
    table = {}
    for r in results:
        stem = os.path.basename(r["path"])[:-4]
        kind, name = stem.split("_", 1)
        key = "pendulum" if name.startswith("user_") else name
        table.setdefault(key, {})[kind] = r
    return table


@pytest.fixture(scope="session")
def fmu_dir(built):
    """The folder of :func:`built`'s FMUs (also where a test's loop builds the native ones on first use)."""
    return os.path.dirname(built["example3"]["controller"]["path"])


@pytest.fixture(scope="session")
def reproduction(tmp_path_factory):
    """``hgadapt reproduce --out DIR`` run once per session: (DIR, its metrics.json)."""
    import json

    from hgadapt.cli import main
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out)]) == 0
    with open(out / "metrics.json") as fh:
        return out, json.load(fh)


@pytest.fixture(scope="session")
def third_party(tmp_path_factory):
    """A co-simulation plant FMU that is not hgadapt's (tests/third_party/thirdpartyplant.py), built once."""
    from pythonfmu.builder import FmuBuilder
    out = tmp_path_factory.mktemp("third_party")
    return str(FmuBuilder.build_FMU(os.path.join(REPO, "tests", "third_party", "thirdpartyplant.py"), dest=out))


def assert_picture(path, min_size=100):
    """``path`` is a PNG that decodes to an image of at least ``min_size`` pixels a side with something drawn
    (not one flat colour): more than that a file was written."""
    import matplotlib.image as mpimg
    import numpy as np
    img = mpimg.imread(str(path))
    assert img.ndim == 3 and min(img.shape[:2]) >= min_size, (path, img.shape)
    rgb = img[..., :3]
    packed = np.round(rgb.reshape(-1, 3) * 255).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)
    assert float(np.std(rgb)) > 0.01 and len(np.unique(packed)) > 8, path     # distinct colours (1-D: fast)
