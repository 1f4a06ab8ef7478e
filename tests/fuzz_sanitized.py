"""The native FMUs' staged sources compiled with AddressSanitizer and UBSan, and :mod:`fmu_fuzz_driver` run
on them in a process of its own: what tests/test_native_fuzz.py (FMI 2.0) and tests/test_native_fuzz3.py
(FMI 3.0) share.

:func:`compile_sanitized` stages and compiles; :func:`fuzz_checked` plays one seeded sequence and
asserts what both fuzz tests check of a run (no sanitizer report, no leak in the FMU's code, no
crash, no fmi*Fatal, every refusal with a message, the instance as its twin after every refusal,
the twin's statuses, the instantiation outcomes, the functions the FMU does not provide refused
with Error, fmi3DoStep's outputs); :func:`fuzz_kind` plays one
kind's sequences over the examples, sums them (:func:`add_up`) and asserts they reached deep
(:func:`check_depth`).
"""

import json
import os
import subprocess
import sys
from xml.etree import ElementTree as ET

from hgadapt.native import compiler as native_compiler
from hgadapt.native.build import stage_sources

HERE = os.path.dirname(os.path.abspath(__file__))
DRIVER = os.path.join(HERE, "fmu_fuzz_driver.py")
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
# the lists of a driver report that must be empty
MUST_BE_EMPTY = ("fatal", "refused_without_message", "twin_mismatches", "twin_status_mismatches",
                 "instantiation_mismatches", "step_output_mismatches", "unsupported_not_refused")
COUNTS = ("steps_accepted", "states_restored", "damaged_states_refused", "damaged_states_accepted")


def libasan():
    out = subprocess.run(["cc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(out), f"no libasan beside cc ({out!r})"
    return out


def compile_sanitized(prepared, examples, kinds, root, fmi_version=2):
    """(kind, example) -> (library, modelDescription.xml): the staged sources of each FMU (those its
    ``buildDescription.xml`` lists) compiled with the sanitizers and warnings as errors, in parallel."""
    jobs, out = [], {}
    for ex in examples:
        for kind in kinds:
            folder = root / f"{kind}_{ex}"
            stage_sources(prepared[ex], kind, folder, fmi_version=fmi_version)
            src = folder / "sources"
            build = ET.parse(src / "buildDescription.xml").getroot()
            files = [str(src / f.get("name")) for f in build.iter("SourceFile")]
            lib = folder / f"{build.find('BuildConfiguration').get('modelIdentifier')}.so"
            cmd = ["cc"] + native_compiler.FLAGS + SANITIZE + ["-shared", "-fPIC", f"-I{src}"] + files + \
                  ["-o", str(lib), "-lm"]
            jobs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
            out[kind, ex] = (str(lib), str(folder / "modelDescription.xml"))
    for job in jobs:
        _, err = job.communicate(timeout=600)
        assert job.returncode == 0, err
    return out


def fuzz(lib, md, seed, calls):
    """The driver on (lib, md) in a process of its own, the sanitizer runtime preloaded."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    # Leak checking stays on: Python's own allocations show up as leaks, so a report fails the test only
    # where one of its frames is in the FMU's sources (fmu_leaks).
    env.update(LD_PRELOAD=libasan(), ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=99",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    return subprocess.run([sys.executable, DRIVER, lib, md, str(seed), str(calls)], capture_output=True, text=True,
                          env=env, timeout=600)


def fmu_leaks(stderr):
    blocks = stderr.split("\n\n")
    return [b for b in blocks if ("leak of" in b) and ("/sources/hg_" in b or " in fmi2" in b or " in fmi3" in b
                                                       or " in hg_" in b)]


def fuzz_checked(lib, md, seed, calls):
    """One sequence played and checked (the module docstring); the driver's report."""
    run = fuzz(lib, md, seed, calls)
    err = run.stderr
    assert "ERROR: AddressSanitizer" not in err and "runtime error" not in err, err[-4000:]
    assert fmu_leaks(err) == [], fmu_leaks(err)[:3]
    # 0, or 99 from LeakSanitizer's report of the Python interpreter's own allocations only
    assert run.returncode == 0 or (run.returncode == 99 and "ERROR: LeakSanitizer" in err), err[-4000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    for key in MUST_BE_EMPTY:
        assert report[key] == [], (key, report[key])
    return report


def add_up(totals, report):
    """Add a driver report to the totals of a kind (created empty by ``add_up({}, ...)``)."""
    if not totals:
        totals.update({"calls": 0, "refused": 0, "statuses": {}, "slowest_call_s": 0.0}, **{k: 0 for k in COUNTS})
    st = report["statuses"]
    totals["calls"] += report["calls"]
    totals["refused"] += st.get("Error", 0) + st.get("Discard", 0)
    for key in COUNTS:
        totals[key] += report[key]
    for name, count in st.items():
        totals["statuses"][name] = totals["statuses"].get(name, 0) + count
    totals["slowest_call_s"] = max(totals["slowest_call_s"], report["slowest_call_s"])
    return totals


def check_depth(totals, calls):
    """The sequences reach deep: many accepted steps and restored states, many refusals, damaged states."""
    assert totals["calls"] >= calls
    n = totals["calls"]
    assert totals["steps_accepted"] > n // 10 and totals["refused"] > n // 10, totals
    assert totals["states_restored"] > n // 200 and totals["damaged_states_refused"] > n // 200, totals


def fuzz_kind(sanitized, kind, examples, seed, calls):
    """``calls`` checked calls on each example's FMU of ``kind`` (seeds ``seed``, ``seed + 1`` ...), the
    totals checked for depth; returns the totals."""
    totals = {}
    for i, ex in enumerate(examples):
        add_up(totals, fuzz_checked(*sanitized[kind, ex], seed + i, calls))
    check_depth(totals, len(examples) * calls)
    return totals
