"""Cost of one co-simulation step of each hgadapt FMU through fmpy, and of the native ones in a C host.

    python benchmarks/bench_fmu.py [--steps N] [--fmus DIR]

Per FMU and step: setReal (the inputs) + doStep + getReal (the outputs a master
reads), measured two ways:

- ``fmpy API``: the FMU2Slave methods (setReal/doStep/getReal), which build
  ctypes arrays at every call;
- ``ctypes``: the same three FMI functions called directly with value
  references and buffers prepared once (what a tight master loop does).

A trivial pythonfmu FMU (one input, one output, do_step returns True) is
measured the same way as the floor set by pythonfmu and fmpy themselves.
The native (C) controllers (``--runtime native``) are measured beside the
pythonfmu ones in the same process, and then in the project's C host
(tests/c_host/fmu_host.c: setReal + doStep + getReal, no Python in the process).
Prints a table in microseconds per step (best of 3 runs).
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import sys
import tempfile
import time

TRIVIAL = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Real


class TrivialBench(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        self.y = self.u
        return True
'''

SIGNALS = {
    "controller": (lambda n: ["y", "yr"] + [f"yr_d{k}" for k in range(1, n + 1)], ["u", "v", "theta_hat_1"]),
    "plant": (lambda n: ["u"], ["y"]),          # u = 0 (Example 3 escapes in finite time open loop)
    "reference": (lambda n: [], None),
    "trivial": (lambda n: ["u"], ["y"]),
}


def measure(inst, kind, n, steps, h):
    from hgadapt.cosim.fmu import FMUInstance  # noqa: F401  (for the type)
    ins_names, outs = SIGNALS[kind]
    ins = ins_names(n)
    if outs is None:
        outs = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
    f = inst.fmu
    in_vr = [inst.vr[v] for v in ins]
    out_vr = [inst.vr[v] for v in outs]
    values = [0.1] * len(ins)
    amp = 0.0 if kind == "plant" else 0.1
    best_api = best_raw = math.inf
    k = 0
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(steps):
            if values:
                values[0] = amp * math.sin(k * h)
            if in_vr:
                f.setReal(in_vr, values)
            f.doStep(k * h, h)
            f.getReal(out_vr)
            k += 1
        best_api = min(best_api, (time.perf_counter() - t0) / steps)
        c_in_vr = (ctypes.c_uint * len(in_vr))(*in_vr)
        c_in = (ctypes.c_double * max(1, len(in_vr)))(*(values or [0.0]))
        c_out_vr = (ctypes.c_uint * len(out_vr))(*out_vr)
        c_out = (ctypes.c_double * len(out_vr))()
        comp = f.component
        set_real, get_real, do_step = f.fmi2SetReal, f.fmi2GetReal, f.fmi2DoStep
        n_in, n_out = len(in_vr), len(out_vr)
        t0 = time.perf_counter()
        for _ in range(steps):
            c_in[0] = amp * math.sin(k * h)
            if n_in:
                set_real(comp, c_in_vr, n_in, c_in)
            do_step(comp, k * h, h, 1)
            get_real(comp, c_out_vr, n_out, c_out)
            k += 1
        best_raw = min(best_raw, (time.perf_counter() - t0) / steps)
    return best_api * 1e6, best_raw * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--fmus", help="folder with the FMUs of `hgadapt build` (default: build them now)")
    args = ap.parse_args(argv)
    from pythonfmu.builder import FmuBuilder

    from hgadapt.build import build
    from hgadapt.cosim.fmu import FMUInstance

    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_")
    folder = args.fmus
    if folder is None:
        folder = os.path.join(tmp, "fmus")
        build(["example1", "example2", "example3"], folder, validate=False, runtime="python")
        build(["example1", "example2", "example3"], folder, validate=False, runtime="native")
    script = os.path.join(tmp, "trivial_bench.py")
    with open(script, "w") as fh:
        fh.write(TRIVIAL)
    trivial = FmuBuilder.build_FMU(script, dest=os.path.join(tmp, "trivial_bench.fmu"))
    rows = [("trivial pythonfmu FMU", "trivial", str(trivial), 1)]
    orders = {"example1": 4, "example2": 2, "example3": 3}
    for name, n in orders.items():
        for kind in ("controller", "plant", "reference"):
            rows.append((f"{kind} {name}", kind, os.path.join(folder, f"{kind}_{name}.fmu"), n))
            native = os.path.join(folder, f"{kind}_{name}_native.fmu")
            if os.path.isfile(native):
                rows.append((f"{kind} {name} native", kind, native, n))
    h = 1e-3
    print(f"{'FMU':<31} {'fmpy API us/step':>17} {'ctypes us/step':>15}")
    api_of = {}
    for label, kind, fmu, n in rows:
        inst = FMUInstance(fmu, label.replace(" ", "_"), logging=False)
        inst.initialize()
        api, raw = measure(inst, kind, n, args.steps, h)
        inst.free()
        api_of[label] = (api, raw)
        ratio = ""
        if label.endswith(" native") and label[:-7] in api_of:
            pa, pr = api_of[label[:-7]]
            ratio = f"   ({api / pa:.2f} x / {raw / pr:.2f} x the pythonfmu FMU)"
        print(f"{label:<31} {api:17.2f} {raw:15.2f}{ratio}")
    print(f"({args.steps} steps of h = {h} s per run, best of 3; Python {sys.version.split()[0]})")
    host_rows = c_host_rows(folder, tmp, h)
    if host_rows:
        print(f"\n{'native FMU in the C host':<31} {'us/step':>17}")
        for label, us in host_rows:
            print(f"{label:<31} {us:17.3f}")
        print("(1e6 steps, best of 3; setReal of the inputs + doStep + getReal of u, v, theta_hat_1)")


def c_host_rows(folder, tmp, h, steps=1_000_000):
    """us per step of each native controller in tests/c_host/fmu_host.c (no Python in the process)."""
    import re
    import shutil
    import subprocess
    import zipfile
    from xml.etree import ElementTree as ET
    cc = shutil.which("cc")
    if cc is None:
        return []
    host = os.path.join(tmp, "fmu_host")
    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "c_host", "fmu_host.c")
    subprocess.run([cc, "-O2", "-o", host, src, "-ldl", "-lm"], check=True)
    out = []
    for name in ("example1", "example2", "example3"):
        fmu = os.path.join(folder, f"controller_{name}_native.fmu")
        if not os.path.isfile(fmu):
            continue
        unz = os.path.join(tmp, f"host_{name}")
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(unz)
            md = ET.fromstring(zf.read("modelDescription.xml"))
        vr = {sv.get("name"): sv.get("valueReference") for sv in md.find("ModelVariables")}
        args = [host, unz, md.find("CoSimulation").get("modelIdentifier"), md.get("guid"), str(h), str(steps),
                "-i", f"{vr['y']}=0.2,3,0.1", "-i", f"{vr['yr']}=0.1,1,0", "-o", vr["u"], "-o", vr["v"],
                "-o", vr["theta_hat_1"], "-q", "-t"]
        best = min(float(re.search(r"([0-9.]+) us per step", subprocess.run(
            args, capture_output=True, text=True, check=True).stderr).group(1)) for _ in range(3))
        out.append((f"controller {name} native", best))
    return out


if __name__ == "__main__":
    main()
