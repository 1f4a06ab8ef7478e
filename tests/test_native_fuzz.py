"""Issue 18: random FMI 2.0 call sequences, with damaged inputs and damaged states, against the native
controller, plant and reference FMUs compiled from their own ``sources/`` with AddressSanitizer and
UBSan.

The sequences come from :mod:`fmu_fuzz` (seeded: the same calls every run, and replayable against
another build of the same FMU); :mod:`fmu_fuzz_driver` plays them with ctypes in a process of its
own with the sanitizer runtime preloaded, on the instance and on an untouched twin.  Checked: no
sanitizer report, no crash, no hang (each process has a bounded wait), no fmi2Fatal, every refusal
(fmi2Error or fmi2Discard) with a logged message, and after every refusal the instance reads and
serializes exactly as its twin (the FMU is unchanged).

In CI each kind gets ``HGADAPT_FUZZ_CALLS`` (default 1700) calls per example, 5,100 per kind over
Examples 1-3.  The by-hand run of the issue: ``HGADAPT_FUZZ_CALLS=10000`` (30,000 per kind).

The same sequences, without sanitizers, against the pythonfmu FMUs (:mod:`fmu_fuzz_compare`: the
shipped native FMU and the pythonfmu FMU of the same design played in lockstep): no crash, no
fmi2Fatal, every refusal with a message, and call for call the native FMU's status.
``HGADAPT_PY_FUZZ_CALLS`` (default 340) calls per example, 1,020 per kind; by hand 10,000
(30,000 per kind).
"""

import json
import os
import subprocess
import sys

import pytest

from fuzz_sanitized import compile_sanitized, fuzz_kind

HERE = os.path.dirname(os.path.abspath(__file__))
KINDS = ("controller", "plant", "reference")
EXAMPLES = ("example1", "example2", "example3")
CALLS = int(os.environ.get("HGADAPT_FUZZ_CALLS", "1700"))
SEEDS = {"controller": 18001, "plant": 18002, "reference": 18003}
COMPARE = os.path.join(HERE, "fmu_fuzz_compare.py")
PY_CALLS = int(os.environ.get("HGADAPT_PY_FUZZ_CALLS", "340"))


@pytest.fixture(scope="module")
def sanitized(prepared, tmp_path_factory):
    """(kind, example) -> (library, modelDescription.xml): staged sources compiled with the sanitizers."""
    return compile_sanitized(prepared, EXAMPLES, KINDS, tmp_path_factory.mktemp("fuzz"))


@pytest.mark.parametrize("kind", KINDS)
def test_random_call_sequences_with_damaged_inputs_and_states_under_sanitizers(sanitized, kind):
    totals = fuzz_kind(sanitized, kind, EXAMPLES, SEEDS[kind], CALLS)
    print(kind, json.dumps(totals))


def test_the_sequences_are_the_same_for_a_seed_in_any_process(sanitized):
    """A second runner (another build, another runtime) replays the very calls: generate is deterministic."""
    import fmu_fuzz
    _, md = sanitized["controller", "example3"]
    info = fmu_fuzz.variables_of(md)
    here = json.dumps(fmu_fuzz.generate(info, 5, 300))
    code = (f"import sys, json; sys.path.insert(0, {HERE!r}); import fmu_fuzz; "
            f"print(json.dumps(fmu_fuzz.generate(fmu_fuzz.variables_of({md!r}), 5, 300)))")
    there = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert there.returncode == 0, there.stderr
    assert there.stdout.strip() == here
    assert here != json.dumps(fmu_fuzz.generate(info, 6, 300))


@pytest.fixture(scope="module")
def shipped(prepared, tmp_path_factory):
    """(kind, example) -> path of the native FMU as hgadapt build writes it (no sanitizers)."""
    from hgadapt.native.build import build_native
    out = tmp_path_factory.mktemp("fuzz_shipped")
    return {(k, ex): build_native(prepared[ex], k, out, validate=False)["path"] for ex in EXAMPLES for k in KINDS}


@pytest.mark.parametrize("kind", KINDS)
def test_the_python_fmus_answer_the_same_sequences_with_the_native_fmus_statuses(shipped, built, kind, tmp_path):
    totals = {"calls": 0, "compared": 0, "damaged_states": {}}
    for i, ex in enumerate(EXAMPLES):
        run = subprocess.run([sys.executable, COMPARE, shipped[kind, ex], built[ex][kind]["path"],
                              str(SEEDS[kind] + 100 + i), str(PY_CALLS), str(tmp_path / ex)],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-4000:]                  # no crash, in either FMU
        report = json.loads(run.stdout.strip().splitlines()[-1])
        assert report["fatal"] == {"native": [], "python": []}, report["fatal"]
        assert report["refused_without_message"] == {"native": [], "python": []}, report["refused_without_message"]
        assert report["mismatches"] == [], report["mismatches"]
        assert report["variables_missing_in_python"] == []
        totals["calls"] += report["calls"]
        totals["compared"] += report["compared"]
        for k, v in report["damaged_states"].items():
            totals["damaged_states"][k] = totals["damaged_states"].get(k, 0) + v
        st = report["statuses"]["python"]
        assert st.get("OK", 0) > report["calls"] // 5 and st.get("Error", 0) + st.get("Discard", 0) > report["calls"] // 10
    # all but the format-dependent outcomes of damaged states are compared
    assert totals["compared"] >= 0.8 * totals["calls"], totals
    print(kind, json.dumps(totals))
