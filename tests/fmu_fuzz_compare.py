"""Play one :mod:`fmu_fuzz` sequence on a native FMU and on the pythonfmu FMU of the same design, in lockstep.

``python fmu_fuzz_compare.py NATIVE.fmu PYTHON.fmu SEED N_CALLS [WORKDIR]`` (or :func:`compare`) unzips both
FMUs, loads both binaries with ctypes in this one process (the pythonfmu FMU through its status
shim) and plays every call of ``fmu_fuzz.generate(variables_of(native modelDescription), SEED,
N_CALLS)`` on each (value references mapped by variable name; a value reference neither FMU has
stays one neither has).  Each FMU keeps its own bookkeeping (its communication points, its state
slots), as :class:`fmu_fuzz_driver.Runner` does.  Printed (a JSON object on the last line):

``calls``, ``compared`` (calls whose statuses are compared), ``statuses`` (per FMU, count by
status), ``mismatches`` (the calls the two FMUs answered with different statuses: index, call,
both statuses and what each logged), ``fatal`` (per FMU), ``refused_without_message`` (per
FMU), ``damaged_states`` (the outcomes of fmi2DeSerializeFMUstate of damaged bytes, by pair
``native/python``) and ``slowest_call_s`` (per FMU).

The two state formats differ (the native FMU's binary record, the shim's header before the
Python FMU's JSON), so a byte damage at one position hits different fields in each: the
outcome of deserializing damaged bytes is format-dependent and counted, not compared.  So that
such a state never makes the two runs part, a state slot that received damaged bytes either
FMU accepted is freed in both (both slots then empty).  Every other call is compared: the
calling sequence, every set and get (damaged values, NULL arrays, unknown references), steps
(wrong points, bad sizes, the plant's cap), undamaged states and their serialization, foreign
states, the status functions, the unsupported functions, bad instantiations.
"""

from __future__ import annotations

import ctypes as C
import json
import os
import sys
import tempfile
import time
import zipfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fmu_fuzz  # noqa: E402
import fmu_fuzz_driver as D  # noqa: E402

NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def unzip(fmu, dest):
    """(library, modelDescription.xml, resources folder) of an FMU unzipped into ``dest``."""
    from xml.etree import ElementTree as ET
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    md = os.path.join(dest, "modelDescription.xml")
    ident = ET.parse(md).getroot().find("CoSimulation").get("modelIdentifier")
    return os.path.join(dest, "binaries", "linux64", ident + ".so"), md, os.path.join(dest, "resources")


class _Map:
    """Value references of the native FMU -> the Python FMU's, by variable name."""

    def __init__(self, native, python):
        by_name = {v["name"]: v["vr"] for v in python["variables"]}
        self.vr = {v["vr"]: by_name[v["name"]] for v in native["variables"] if v["name"] in by_name}
        self.missing = sorted(v["name"] for v in native["variables"] if v["name"] not in by_name)
        top_n = max(v["vr"] for v in native["variables"])
        top_p = max(v["vr"] for v in python["variables"])
        self.shift = max(top_p - top_n, 0)

    def __call__(self, vr):
        if vr in self.vr:
            return self.vr[vr]
        return min(vr + self.shift, 2 ** 32 - 1)        # unknown to the native FMU: unknown to the other too

    def call(self, call):
        op = call[0]
        if op == "set":
            return ["set", call[1], [[self(vr), v] for vr, v in call[2]], call[3]]
        if op == "get":
            return ["get", call[1], [self(vr) for vr in call[2]], call[3]]
        if op == "deserialize":
            damages = [[d[0], self(d[1])] + d[2:] if d[0] == "replace_f64" else d for d in call[3]]
            return ["deserialize", call[1], call[2], damages, call[4]]
        return call


def _status(st):
    return NAMES[st] if st is not None and 0 <= st <= 5 else str(st)


def compare(native_fmu, python_fmu, seed, n_calls, workdir=None, trace=None):
    """Play the sequence of (seed, n_calls) on both FMUs; the report described in the module docstring.

    ``trace``: (first, last) call index whose statuses and messages are printed to standard error.
    """
    os.environ.setdefault("HGADAPT_FMU_STDERR", "0")    # the Python FMUs' errors reach the logger; no echo
    work = workdir or tempfile.mkdtemp(prefix="fuzz_compare_")
    lib_n, md_n, res_n = unzip(native_fmu, os.path.join(work, "native"))
    lib_p, md_p, res_p = unzip(python_fmu, os.path.join(work, "python"))
    info_n, info_p = fmu_fuzz.variables_of(md_n), fmu_fuzz.variables_of(md_p)
    vr_map = _Map(info_n, info_p)
    calls = fmu_fuzz.generate(info_n, seed, n_calls)
    runners = {"native": D.Runner(lib_n, info_n, res_n), "python": D.Runner(lib_p, info_p, res_p)}
    for r in runners.values():
        r.instantiate(0)
    report = {"calls": len(calls), "compared": 0, "statuses": {k: {} for k in runners}, "mismatches": [],
              "fatal": {k: [] for k in runners}, "refused_without_message": {k: [] for k in runners},
              "damaged_states": {}, "slowest_call_s": {k: 0.0 for k in runners},
              "variables_missing_in_python": vr_map.missing}

    def note(lst, i, call, extra=None):
        if len(lst) < 20:
            lst.append([i, D._short(call)] + ([extra] if extra is not None else []))

    for i, call in enumerate(calls):
        if call[0] == "instantiate":
            for r in runners.values():
                r.free(0)
                r.instantiate(0)
                r.new_run()
            continue
        played, said, changed = {}, {}, {}
        for name, r in runners.items():
            c = vr_map.call(call) if name == "python" else call
            if c[0] == "step":
                c = ["step", r.time_of(c[1]), r.step_of(c[2])]
            if c[0] == "deserialize":
                blob = r.serialized(0, c[1])
                saved = r.slot_run[c[1]]
                changed[name] = blob is not None and r.damaged(blob, c[3], c[4], saved and saved[3],
                                                               saved and saved[1]) != blob
            del r.messages[:]
            t = time.perf_counter()
            st = r.play(0, c)
            dt = time.perf_counter() - t
            report["slowest_call_s"][name] = max(report["slowest_call_s"][name], dt)
            played[name], said[name] = (c, st), list(r.messages)
            if st is None:
                continue
            report["statuses"][name][_status(st)] = report["statuses"][name].get(_status(st), 0) + 1
            if st in (D.FATAL, D.PENDING) or not 0 <= st <= 5:
                note(report["fatal"][name], i, c, _status(st))
            elif st in (D.DISCARD, D.ERROR) and not (c[0] == "bad_instantiate" and
                                                    c[1] in ("null_callbacks", "null_logger")):
                if not any(s >= D.DISCARD for s, _ in r.messages):
                    note(report["refused_without_message"][name], i, c)
        (cn, st_n), (cp, st_p) = played["native"], played["python"]
        if trace and trace[0] <= i <= trace[1]:
            print(i, D._short(cn), _status(st_n), _status(st_p), said, file=sys.stderr)
        if call[0] == "deserialize" and any(changed.values()):
            # damaged bytes: the outcome depends on the format; a slot either FMU filled is emptied in both
            key = f"{_status(st_n)}/{_status(st_p)}"
            report["damaged_states"][key] = report["damaged_states"].get(key, 0) + 1
            if (st_n is not None and st_n <= D.WARNING) or (st_p is not None and st_p <= D.WARNING):
                for r in runners.values():
                    s = r.slots[0][call[2]]
                    if s is not None:
                        r.L.FreeFMUstate(r.comp[0], C.byref(C.c_void_p(s)))
                        r.slots[0][call[2]] = None
                continue
        else:
            if st_n is not None or st_p is not None:
                report["compared"] += 1
            if st_n != st_p:
                note(report["mismatches"], i, cn, {"native": _status(st_n), "python": _status(st_p),
                                                   "native_said": [m for _, m in said["native"]][-2:],
                                                   "python_said": [m for _, m in said["python"]][-2:]})
        for name, (c, st) in played.items():
            if st is not None and st <= D.WARNING:
                runners[name].accepted(c)
    for r in runners.values():
        r.free(0)
    return report


def main(argv):
    report = compare(argv[1], argv[2], int(argv[3]), int(argv[4]), workdir=argv[5] if len(argv) > 5 else None)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
