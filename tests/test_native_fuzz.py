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

from hgadapt.native import compiler as native_compiler
from hgadapt.native.build import stage_sources

HERE = os.path.dirname(os.path.abspath(__file__))
DRIVER = os.path.join(HERE, "fmu_fuzz_driver.py")
KINDS = ("controller", "plant", "reference")
EXAMPLES = ("example1", "example2", "example3")
CALLS = int(os.environ.get("HGADAPT_FUZZ_CALLS", "1700"))
SEEDS = {"controller": 18001, "plant": 18002, "reference": 18003}
COMPARE = os.path.join(HERE, "fmu_fuzz_compare.py")
PY_CALLS = int(os.environ.get("HGADAPT_PY_FUZZ_CALLS", "340"))
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]


def _libasan():
    out = subprocess.run(["cc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(out), f"no libasan beside cc ({out!r})"
    return out


@pytest.fixture(scope="module")
def sanitized(prepared, tmp_path_factory):
    """(kind, example) -> (library, modelDescription.xml): staged sources compiled with the sanitizers."""
    from xml.etree import ElementTree as ET
    root = tmp_path_factory.mktemp("fuzz")
    jobs, out = [], {}
    for ex in EXAMPLES:
        for kind in KINDS:
            folder = root / f"{kind}_{ex}"
            stage_sources(prepared[ex], kind, folder)
            md = folder / "modelDescription.xml"
            cs = ET.parse(md).getroot().find("CoSimulation")
            src = folder / "sources"
            files = [str(src / f.get("name")) for f in cs.find("SourceFiles")]
            lib = folder / f"{cs.get('modelIdentifier')}.so"
            cmd = ["cc"] + native_compiler.FLAGS + SANITIZE + ["-shared", "-fPIC", f"-I{src}"] + files + \
                  ["-o", str(lib), "-lm"]
            jobs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
            out[kind, ex] = (str(lib), str(md))
    for job in jobs:
        _, err = job.communicate(timeout=600)
        assert job.returncode == 0, err
    return out


def _fuzz(lib, md, seed, calls):
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    # Leak checking stays on: Python's own allocations show up as leaks, so a report fails the test only
    # where one of its frames is in the FMU's sources (below).
    env.update(LD_PRELOAD=_libasan(), ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=99",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    return subprocess.run([sys.executable, DRIVER, lib, md, str(seed), str(calls)], capture_output=True, text=True,
                          env=env, timeout=600)


def _fmu_leaks(stderr):
    blocks = stderr.split("\n\n")
    return [b for b in blocks if ("leak of" in b) and ("/sources/hg_" in b or " in fmi2" in b or " in hg_" in b)]


@pytest.mark.parametrize("kind", KINDS)
def test_random_call_sequences_with_damaged_inputs_and_states_under_sanitizers(sanitized, kind):
    totals = {"calls": 0, "steps_accepted": 0, "states_restored": 0, "damaged_states_refused": 0,
              "damaged_states_accepted": 0, "refused": 0, "statuses": {}, "slowest_call_s": 0.0}
    for i, ex in enumerate(EXAMPLES):
        lib, md = sanitized[kind, ex]
        run = _fuzz(lib, md, SEEDS[kind] + i, CALLS)
        err = run.stderr
        assert "ERROR: AddressSanitizer" not in err and "runtime error" not in err, err[-4000:]
        assert _fmu_leaks(err) == [], _fmu_leaks(err)[:3]
        # 0, or 99 from LeakSanitizer's report of the Python interpreter's own allocations only
        assert run.returncode == 0 or (run.returncode == 99 and "ERROR: LeakSanitizer" in err), err[-4000:]
        report = json.loads(run.stdout.strip().splitlines()[-1])
        assert report["fatal"] == [], report["fatal"]
        assert report["refused_without_message"] == [], report["refused_without_message"]
        assert report["twin_mismatches"] == [], report["twin_mismatches"]
        assert report["twin_status_mismatches"] == [], report["twin_status_mismatches"]
        st = report["statuses"]
        totals["calls"] += report["calls"]
        totals["refused"] += st.get("Error", 0) + st.get("Discard", 0)
        for key in ("steps_accepted", "states_restored", "damaged_states_refused", "damaged_states_accepted"):
            totals[key] += report[key]
        for name, count in st.items():
            totals["statuses"][name] = totals["statuses"].get(name, 0) + count
        totals["slowest_call_s"] = max(totals["slowest_call_s"], report["slowest_call_s"])
    # the sequences reach deep: many accepted steps and restored states, many refusals, damaged states
    assert totals["calls"] >= 3 * CALLS
    n = totals["calls"]
    assert totals["steps_accepted"] > n // 10 and totals["refused"] > n // 10, totals
    assert totals["states_restored"] > n // 200 and totals["damaged_states_refused"] > n // 200, totals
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
