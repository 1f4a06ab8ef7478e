"""Random FMI 3.0 call sequences, with damaged inputs and damaged states, against the native FMI 3.0
controller, plant and reference FMUs (hg_fmi3.c on the hg_fmi2.c engine) compiled from their own
``sources/`` with AddressSanitizer and UBSan: the FMI 3.0 counterpart of tests/test_native_fuzz.py.

The sequences are :mod:`fmu_fuzz`'s in its FMI 3.0 mode (the FMI 2.0 calls, drawn alike, in FMI 3.0
terms: the experiment given to fmi3EnterInitializationMode, nValues right and wrong, fmi3Boolean,
fmi3DoStep's output arguments and NULL ones, NULL pointers to the state functions, the instantiation
variants, the types the FMU has no variable of, the functions it refuses); :class:`fmu_fuzz_driver.Runner3` plays them in a process of
its own with the sanitizer runtime preloaded, on the instance and on an untouched twin.  Checked, as
for FMI 2.0 (:mod:`fuzz_sanitized`): no sanitizer report, no crash, no hang, no fmi3Fatal, every
refusal (fmi3Error or fmi3Discard) with a logged message, after every refusal the instance reads and
serializes exactly as its twin; and that the allowed instantiations give an instance and the bad
ones none, and fmi3DoStep's outputs (no event, no early return; an accepted step ends at t + h, a
refused one says terminateSimulation and the time the FMU stayed at).

In CI each kind gets ``HGADAPT_FUZZ3_CALLS`` (default 10000) calls per example, 30,000 per kind over
Examples 1-3.  The by-hand run: ``HGADAPT_FUZZ3_CALLS=100000`` (300,000 per kind).
"""

import json
import os

import pytest

import fmu_fuzz
from fuzz_sanitized import compile_sanitized, fuzz_kind
from hgadapt.native.build import stage_sources

KINDS = ("controller", "plant", "reference")
EXAMPLES = ("example1", "example2", "example3")
CALLS = int(os.environ.get("HGADAPT_FUZZ3_CALLS", "10000"))
SEEDS = {"controller": 30001, "plant": 30002, "reference": 30003}


@pytest.fixture(scope="module")
def sanitized3(prepared, tmp_path_factory):
    """(kind, example) -> (library, modelDescription.xml): FMI 3.0 staged sources compiled with the sanitizers."""
    return compile_sanitized(prepared, EXAMPLES, KINDS, tmp_path_factory.mktemp("fuzz3"), fmi_version=3)


@pytest.mark.parametrize("kind", KINDS)
def test_random_fmi3_call_sequences_with_damaged_inputs_and_states_under_sanitizers(sanitized3, kind):
    totals = fuzz_kind(sanitized3, kind, EXAMPLES, SEEDS[kind], CALLS)
    # the FMI 3.0 calls are there, and answered
    st = totals["statuses"]
    assert st.get("OK", 0) > totals["calls"] // 5 and st.get("Error", 0) > totals["calls"] // 20, totals
    print(kind, json.dumps(totals))


def test_the_fmi3_sequences_make_every_fmi3_call(sanitized3):
    """The FMI 3.0 mode draws each of its own calls (every refused function, every other type, every
    instantiation variant, each NULL output of fmi3DoStep, each NULL pointer of the state functions,
    wrong nValues): all are in the sequences
    the fuzz test above plays."""
    calls = []
    for kind in KINDS:
        for i, ex in enumerate(EXAMPLES):
            calls += fmu_fuzz.generate(fmu_fuzz.variables_of(sanitized3[kind, ex][1]), SEEDS[kind] + i, CALLS)
    seen = {(c[0], c[1]) for c in calls if c[0] in ("unsupported", "other_type", "bad_instantiate", "null_args")}
    assert {("unsupported", n) for n in fmu_fuzz.UNSUPPORTED3} <= seen
    assert {("other_type", n) for n in fmu_fuzz.OTHER_TYPES3} <= seen
    assert {("bad_instantiate", n) for n in fmu_fuzz.BAD_INSTANTIATE3} <= seen
    assert {("null_args", n) for n in fmu_fuzz.NULL_ARGS3} <= seen
    assert {c[3] for c in calls if c[0] == "step"} == set(fmu_fuzz.STEP_OUTPUTS) | {None}
    assert {c[3] for c in calls if c[0] in ("set", "get")} >= {"nvalues_more", "nvalues_less", "null_values",
                                                                "null_vrs"}
    enter = [c for c in calls if c[0] == "enter"]
    assert all(len(c) == 6 for c in enter) and any(c[1] for c in enter)           # with and without tolerance
    assert not any(c[0] in ("setup", "status") for c in calls)                     # FMI 2.0 only


def test_the_fmi3_description_reads_as_the_fmi2_one_with_time(prepared, sanitized3, tmp_path):
    """variables_of reads an FMI 3.0 modelDescription.xml as the FMI 2.0 one of the same FMU (the types
    under their FMI 2.0 names), plus the independent variable time."""
    for kind in KINDS:
        stage_sources(prepared["example2"], kind, tmp_path / kind)
        two = fmu_fuzz.variables_of(tmp_path / kind / "modelDescription.xml")
        three = fmu_fuzz.variables_of(sanitized3[kind, "example2"][1])
        assert (two["fmi_version"], three["fmi_version"]) == (2, 3)
        time = [v for v in three["variables"] if v["causality"] == "independent"]
        assert [(v["name"], v["type"]) for v in time] == [("time", "Real")]
        assert [v for v in three["variables"] if v not in time] == two["variables"]
        assert three["default_step"] == two["default_step"] and three["guid"] != two["guid"]
