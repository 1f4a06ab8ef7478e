"""Bad FMI 3.0 calls on a native hgadapt controller's shared library, through ctypes alone (no fmpy).

``python fmi3_bad_calls.py LIB TOKEN RESOURCES`` plays a fixed sequence of calls (refused ones among
accepted ones: outputs before initialization, the wrong type, nValues that is not nValueReferences,
a type the FMU has no variable of, setting time, a step that does not continue the last, NULL output
arguments of fmi3DoStep, a damaged state, event mode and clocks, instantiation with event mode or another
token) and prints one JSON object: ``results`` (name, status), ``messages`` (status, text) and
``terminate`` (fmi3DoStep's terminateSimulation after the refused step).  Run it in a process of its own
with the library built with sanitizers and their runtime preloaded: a report ends the process.
"""

import ctypes as C
import json
import sys

LOG = C.CFUNCTYPE(None, C.c_void_p, C.c_int, C.c_char_p, C.c_char_p)

# value references of the controller of Example 3 (tests/test_fmi3.py checks them by name)
U, V_SATURATED, TIME = 20, 26, 1000000


def main(lib_path, token, resources):
    lib = C.CDLL(lib_path)
    messages = []

    @LOG
    def log(env, status, category, message):
        messages.append((status, message.decode()))

    inst_fn = lib.fmi3InstantiateCoSimulation
    inst_fn.restype = C.c_void_p
    inst_fn.argtypes = [C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool, C.c_bool, C.c_bool, C.c_bool,
                        C.c_void_p, C.c_size_t, C.c_void_p, LOG, C.c_void_p]
    for name in ("fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetInt8", "fmi3GetBoolean", "fmi3DoStep",
                 "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3GetFMUState",
                 "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState",
                 "fmi3SetFMUState", "fmi3FreeFMUState", "fmi3EnterEventMode", "fmi3GetClock",
                 "fmi3UpdateDiscreteStates", "fmi3Terminate", "fmi3Reset"):
        getattr(lib, name).restype = C.c_int
    results = []

    def rec(name, status):
        results.append((name, int(status)))

    def vrs(*v):
        return (C.c_uint32 * len(v))(*v)

    b = token.encode()
    res = resources.encode()
    c = C.c_void_p(inst_fn(b"c", b, res, False, True, False, False, None, 0, None, log, None))
    rec("instantiate", 0 if c.value else 3)
    out = (C.c_double * 4)()
    rec("get before init", lib.fmi3GetFloat64(c, vrs(U), C.c_size_t(1), out, C.c_size_t(1)))
    rec("enter init", lib.fmi3EnterInitializationMode(c, C.c_bool(False), C.c_double(0), C.c_double(0),
                                                      C.c_bool(False), C.c_double(0)))
    rec("exit init", lib.fmi3ExitInitializationMode(c))
    rec("get Boolean as Float64", lib.fmi3GetFloat64(c, vrs(V_SATURATED), C.c_size_t(1), out, C.c_size_t(1)))
    rec("nValues", lib.fmi3GetFloat64(c, vrs(U), C.c_size_t(1), out, C.c_size_t(2)))
    i8 = (C.c_int8 * 1)()
    rec("get Int8", lib.fmi3GetInt8(c, vrs(U), C.c_size_t(1), i8, C.c_size_t(1)))
    rec("set time", lib.fmi3SetFloat64(c, vrs(TIME), C.c_size_t(1), out, C.c_size_t(1)))
    rec("get time and u", lib.fmi3GetFloat64(c, vrs(TIME, U), C.c_size_t(2), out, C.c_size_t(2)))
    flag = (C.c_bool * 1)()
    rec("get Boolean", lib.fmi3GetBoolean(c, vrs(V_SATURATED), C.c_size_t(1), flag, C.c_size_t(1)))
    ev, term, early, last = C.c_bool(), C.c_bool(), C.c_bool(), C.c_double()
    refs = [C.byref(ev), C.byref(term), C.byref(early), C.byref(last)]
    h = C.c_double(1e-3)
    rec("step from 5", lib.fmi3DoStep(c, C.c_double(5.0), h, C.c_bool(True), *refs))
    terminate = term.value
    rec("step NULL outputs", lib.fmi3DoStep(c, C.c_double(0.0), h, C.c_bool(True), None, None, None, None))
    rec("step", lib.fmi3DoStep(c, C.c_double(0.0), h, C.c_bool(True), *refs))
    state = C.c_void_p()
    rec("get state", lib.fmi3GetFMUState(c, C.byref(state)))
    size = C.c_size_t()
    rec("state size", lib.fmi3SerializedFMUStateSize(c, state, C.byref(size)))
    blob = (C.c_uint8 * size.value)()
    rec("serialize", lib.fmi3SerializeFMUState(c, state, blob, size))
    damaged = (C.c_uint8 * size.value)(*blob)
    damaged[size.value // 2] ^= 0xFF
    other = C.c_void_p()
    rec("deserialize damaged", lib.fmi3DeserializeFMUState(c, damaged, size, C.byref(other)))
    rec("deserialize", lib.fmi3DeserializeFMUState(c, blob, size, C.byref(other)))
    rec("set state", lib.fmi3SetFMUState(c, other))
    rec("free state", lib.fmi3FreeFMUState(c, C.byref(state)))
    rec("free state 2", lib.fmi3FreeFMUState(c, C.byref(other)))
    rec("event mode", lib.fmi3EnterEventMode(c))
    clk = (C.c_bool * 1)()
    rec("get clock", lib.fmi3GetClock(c, vrs(U), C.c_size_t(1), clk))
    bools = [C.c_bool() for _ in range(5)]
    rec("update discrete states", lib.fmi3UpdateDiscreteStates(c, *[C.byref(x) for x in bools], C.byref(last)))
    rec("terminate", lib.fmi3Terminate(c))
    rec("reset", lib.fmi3Reset(c))
    lib.fmi3FreeInstance(c)
    e = inst_fn(b"e", b, res, False, True, True, False, None, 0, None, log, None)
    rec("instantiate with event mode", 0 if e else 3)
    w = inst_fn(b"w", b"{wrong}", res, False, True, False, False, None, 0, None, log, None)
    rec("instantiate with another token", 0 if w else 3)
    print(json.dumps({"results": results, "messages": messages, "terminate": terminate}))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
