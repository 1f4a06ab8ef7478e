"""The loop as one SSP file (``loop_<name>.ssp``) that other tools open, and SSP files read back as loops.

SSP (System Structure and Parameterization, Modelica Association, version 1.0) packs a
``SystemStructure.ssd`` (components, connectors, connections), the FMUs in ``resources/``
and parameter sets (``.ssv``).  :func:`write_ssp` writes the loop hgadapt's master ran:

- the three FMUs (either FMI version) as components ``controller``, ``plant`` and
  ``reference``, each with a connector for every input and output of its FMU (the type and
  causality of its model description);
- the connections exactly as the master connected them (:func:`hgadapt.cosim.closed_loop.run_loop`'s
  ``info["connections"]``); a connection with noise or a delay has no SSP form and is refused;
- the parameters the master set (``info["parameters"]``: epsilon, the sampling period T as
  ``controller.sampling_period``, the observer method, the plant's start) as a parameter set
  ``resources/<name>.ssv`` bound to the system, and from a sweep one more ``.ssv`` per point
  (``resources/points/<run_id>.ssv``, not bound: a tool applies the one it is given);
- the default experiment: start and stop in ``DefaultExperiment``, the step T in its
  annotation ``org.hgadapt.experiment`` (SSP 1.0 has no step size attribute).

The files validate against the SSP 1.0 schemas fmpy ships (``fmpy/ssp/schema``); :func:`validate_ssp`
checks them.  The other way, :func:`read_loop_ssp` (``hgadapt cosim LOOP.ssp``) reads such a file, or one
written by hand, as the loop to run (see its docstring for what it accepts and refuses).
"""

from __future__ import annotations

import math
import os
import zipfile
from xml.dom import minidom
from xml.etree import ElementTree as ET

from .._files import atomic_path
from ..errors import HgadaptError

__all__ = ["write_ssp", "validate_ssp", "NS", "ssp_parameter_set", "read_loop_ssp", "SSPLoop"]

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)

EXPERIMENT_ANNOTATION = "org.hgadapt.experiment"
_SSC_TYPE = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Boolean": "Boolean",
             "String": "String", "Enumeration": "Enumeration"}


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _xml(root):
    return minidom.parseString(ET.tostring(root)).toprettyxml(indent="  ", encoding="UTF-8")


def _interface(fmu_path):
    """[(name, causality, SSP type)] of an FMU's inputs and outputs, in model-description order."""
    from fmpy import read_model_description
    md = read_model_description(fmu_path)
    out = []
    for v in md.modelVariables:
        if v.causality in ("input", "output"):
            out.append((v.name, v.causality, _SSC_TYPE.get(v.type, v.type)))
    return out


def _literal(value):
    """An .ssv value: (type, text)."""
    if isinstance(value, bool):
        return "Boolean", "true" if value else "false"
    if isinstance(value, int):
        return "Integer", str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise HgadaptError(f"the parameter value {value!r} has no SSP form (not finite)")
        return "Real", repr(value)
    return "String", str(value)


def ssp_parameter_set(parameters, name):
    """An ``ssv:ParameterSet`` Element of ``parameters`` ({fmu: {variable: value}}) named ``name``.

    Parameter names are ``<component>.<variable>`` (the system-level names fmpy's ``simulate_ssp`` applies).
    """
    root = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(root, _q("ssv", "Parameters"))
    for fmu, values in parameters.items():
        for var, value in values.items():
            typ, text = _literal(value)
            p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": f"{fmu}.{var}"})
            ET.SubElement(p, _q("ssv", typ), {"value": text})
    return root


def _start_values(fmu_path):
    from fmpy import read_model_description
    out = {}
    for v in read_model_description(fmu_path).modelVariables:
        if v.causality == "parameter" and v.start is not None:
            t = _SSC_TYPE.get(v.type, v.type)
            text = str(v.start)
            out[v.name] = (float(text) if t == "Real" else int(text) if t == "Integer"
                           else text.lower() in ("true", "1") if t == "Boolean" else text)
    return out


DESIGN_PARAMETERS = ("epsilon", "sampling_period", "observer_method")
"""The controller parameters every parameter set states (the design's, even at the FMU's start values)."""


def loop_parameters(fmus, parameters, step):
    """The parameter set of a loop: what the master set that differs from the FMUs' start values, and the
    controller's epsilon, sampling period (= ``step`` when the master sampled at every step) and observer
    method always.  {component: {variable: value}}.

    A value the FMU starts with anyway is left out: tools read a set value the same way, except fmpy's
    ``simulate_ssp``, which takes an ``.ssv`` Boolean ``false`` for true (docs/hosts-and-tools.md).
    """
    out = {}
    for comp, path in fmus.items():
        start = _start_values(path)
        given = dict(parameters.get(comp, {}))
        if comp == "controller":
            for name in DESIGN_PARAMETERS:
                given.setdefault(name, start.get(name))
            if given.get("sampling_period") in (0, 0.0, None):
                given["sampling_period"] = float(step)
        keep = {}
        for name, value in given.items():
            if value is None:
                continue
            if comp == "controller" and name in DESIGN_PARAMETERS:
                keep[name] = value
            elif name not in start or start[name] != value or type(start[name]) is not type(value):
                keep[name] = value
        out[comp] = keep
    return out


def write_ssp(path, fmus, connections, parameters, start, stop, step, name="loop", points=None):
    """Write the loop as an SSP file; returns its path.

    Parameters
    ----------
    path : path
        The ``.ssp`` to write (atomically).
    fmus : dict
        component name -> FMU path (``controller``, ``plant``, ``reference``).
    connections : list of tuple
        ``(source, target, noise, delay)`` as ``"fmu.variable"`` (``run_loop``'s ``info["connections"]``).
    parameters : dict
        {component: {variable: value}}: the parameter set bound to the system.
    start, stop, step : float
        The default experiment (step = the sampling period T).
    name : str
        The system's name and the bound parameter set's file stem.
    points : list of (str, dict), optional
        More parameter sets (a sweep's points): (name, {component: {variable: value}}).

    Raises
    ------
    HgadaptError
        A connection with measurement noise or a delay (SSP has neither), or an end that is not a
        connector of its FMU.
    """
    for src, dst, noise, delay in connections:
        if noise or delay:
            raise HgadaptError(f"the connection {src} -> {dst} has noise = {noise:g} or delay = {delay}: SSP "
                               "connections have neither; write the SSP from a run without --noise and --delay")
    interfaces = {comp: _interface(p) for comp, p in fmus.items()}
    sources = {comp: f"resources/{os.path.basename(p)}" for comp, p in fmus.items()}
    if len(set(sources.values())) != len(sources):
        raise HgadaptError(f"two components of the SSP would share one FMU file name: {sources}")
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": name})
    bindings = ET.SubElement(system, _q("ssd", "ParameterBindings"))
    ssv_name = f"resources/{name}.ssv"
    ET.SubElement(bindings, _q("ssd", "ParameterBinding"), {"source": ssv_name})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for comp, src in sources.items():
        el = ET.SubElement(elements, _q("ssd", "Component"), {"name": comp, "source": src,
                                                              "type": "application/x-fmu-sharedlibrary"})
        conns = ET.SubElement(el, _q("ssd", "Connectors"))
        for var, causality, typ in interfaces[comp]:
            c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": var, "kind": causality})
            ET.SubElement(c, _q("ssc", typ))
    links = ET.SubElement(system, _q("ssd", "Connections"))
    for src, dst, _, _ in connections:
        (se, sc), (de, dc) = src.split(".", 1), dst.split(".", 1)
        for comp, var, want in ((se, sc, "output"), (de, dc, "input")):
            if comp not in interfaces or (var, want) not in {(v, k) for v, k, _ in interfaces[comp]}:
                raise HgadaptError(f"the connection {src} -> {dst}: {comp}.{var} is not an {want} of the SSP's FMUs")
        ET.SubElement(links, _q("ssd", "Connection"), {"startElement": se, "startConnector": sc,
                                                       "endElement": de, "endConnector": dc})
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"), {"startTime": repr(float(start)),
                                                              "stopTime": repr(float(stop))})
    ann = ET.SubElement(ET.SubElement(exp, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": EXPERIMENT_ANNOTATION})
    ET.SubElement(ann, "Experiment", {"stepSize": repr(float(step))})
    path = str(path)
    with atomic_path(path) as part:
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd", _xml(root))
            for comp, src in sources.items():
                zf.write(fmus[comp], src)
            zf.writestr(ssv_name, _xml(ssp_parameter_set(parameters, name)))
            for point, values in points or ():
                zf.writestr(f"resources/points/{point}.ssv", _xml(ssp_parameter_set(values, point)))
    return path


def validate_ssp(path):
    """The problems of an SSP file against the SSP 1.0 schemas fmpy ships ([] when it validates):
    its ``SystemStructure.ssd`` and every ``.ssv`` in it."""
    from lxml import etree
    import fmpy.ssp.ssd as fmpy_ssd
    schema_dir = os.path.join(os.path.dirname(fmpy_ssd.__file__), "schema")
    problems = []
    with zipfile.ZipFile(path) as zf:
        for member in zf.namelist():
            xsd = ("SystemStructureDescription.xsd" if member.endswith(".ssd") else
                   "SystemStructureParameterValues.xsd" if member.endswith(".ssv") else None)
            if xsd is None:
                continue
            schema = etree.XMLSchema(file=os.path.join(schema_dir, xsd))
            doc = etree.fromstring(zf.read(member))
            if not schema.validate(doc):
                problems += [f"{member} line {e.line}: {e.message}" for e in schema.error_log]
    return problems


def ssp_from_run(path, info, name, stop=None, points=None):
    """:func:`write_ssp` of the loop a :func:`~hgadapt.cosim.closed_loop.run_loop` ran (its ``info``).

    ``stop``: the default experiment's stop time (default the run's); ``points``: a sweep's parameter sets,
    (name, {component: {variable: value}}) each, written as they are given (:func:`loop_parameters` applied).
    """
    fmus = {k: info["paths"][k] for k in ("controller", "plant", "reference")}
    params = loop_parameters(fmus, info["parameters"], info["T"])
    extra = [(pname, loop_parameters(fmus, values, values.get("controller", {}).get("sampling_period", info["T"])))
             for pname, values in points or ()]
    return write_ssp(path, fmus, info["connections"], params, 0.0, info["stop"] if stop is None else stop,
                     info["T"], name=name, points=extra)


def sweep_ssp(path, spec, name):
    """``loop_<name>.ssp`` of a sweep (:class:`~hgadapt.cosim.sweep.SweepSpec`): the loop of its first point
    (one step of it run for the wiring) bound to that point's parameter set, and one ``.ssv`` per point
    (``resources/points/<run_id>.ssv``).  Refused when a point has measurement noise or a delay."""
    from .closed_loop import _controller_params, run_loop
    from .loop_spec import LoopSpec
    from .sweep import plan_runs
    runs = plan_runs(spec)
    bad = [r["run_id"] for r in runs if r["noise"] or r["delay"]]
    if bad:
        raise HgadaptError(f"--ssp-out: {len(bad)} points have measurement noise or a delay, which SSP "
                           "connections cannot carry; sweep without --noise and --delay for an SSP file")
    if spec.plant_fmu or spec.reference_fmu:
        raise HgadaptError("--ssp-out writes hgadapt's own loop: not with a third-party plant or reference "
                           "(write that SSP by hand, then hgadapt sweep LOOP.ssp)")

    def point(run, stop):
        return LoopSpec(target=spec.target, fmu_dir=spec.fmu_dir, epsilon=run["epsilon"], T=run["T"], stop=stop,
                        method=run["method"], y0=run["y0"], plant=dict(run["params"]), runtime=spec.runtime,
                        observer_start=spec.observer_start, ordering=spec.ordering)
    first = runs[0]
    _, info = run_loop(point(first, first["T"]))
    points = []
    for r in runs:
        ls = point(r, spec.stop)
        params = {"controller": _controller_params(ls, info["n"]), "plant": {"y0": float(ls.y0), **ls.plant},
                  "reference": dict(ls.reference)}
        params["controller"]["sampling_period"] = float(r["T"])
        points.append((r["run_id"], params))
    return ssp_from_run(path, info, name, stop=spec.stop, points=points)
