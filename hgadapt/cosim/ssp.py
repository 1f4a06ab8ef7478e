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
  ``controller.sampling_period``, the observer method, what differs from the FMUs' start values):
  each component's bound to it (``resources/<name>_<component>.ssv``, through parameter
  connectors), all of them in one set ``resources/<name>.ssv`` (``component.variable`` names,
  not bound: the file to hand a tool that takes one, such as fmpy's ``simulate_ssp``), and from
  a sweep one more such set per point (``resources/points/<run_id>.ssv``);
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

__all__ = ["write_ssp", "validate_ssp", "NS", "ssp_parameter_set", "read_loop_ssp", "SSPLoop", "sweep_points"]

POINTS = "resources/points/"
"""Where a sweep's SSP keeps one parameter set per point (``<run_id>.ssv``)."""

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


def ssp_parameter_set(parameters, name, relative=False):
    """An ``ssv:ParameterSet`` Element of ``parameters`` ({fmu: {variable: value}}) named ``name``.

    Parameter names are ``<component>.<variable>`` (the system-level names fmpy's ``simulate_ssp`` applies),
    or with ``relative`` the variable's own (a set bound to its component).
    """
    root = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(root, _q("ssv", "Parameters"))
    for fmu, values in parameters.items():
        for var, value in values.items():
            typ, text = _literal(value)
            p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": var if relative else f"{fmu}.{var}"})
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


def write_ssp(path, fmus, connections, parameters, start, stop, step, name="loop", points=None, target=None):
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
    target : str, optional
        The design (catalogue name or design file), written in the system's annotation ``org.hgadapt.loop``
        for ``hgadapt cosim LOOP.ssp``.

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
    ssv_name = f"resources/{name}.ssv"
    own_sets = {}
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for comp, src in sources.items():
        el = ET.SubElement(elements, _q("ssd", "Component"), {"name": comp, "source": src,
                                                              "type": "application/x-fmu-sharedlibrary"})
        conns = ET.SubElement(el, _q("ssd", "Connectors"))
        for var, causality, typ in interfaces[comp]:
            c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": var, "kind": causality})
            ET.SubElement(c, _q("ssc", typ))
        values = parameters.get(comp) or {}
        for var, value in values.items():            # a parameter is set through a connector of its own
            c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": var, "kind": "parameter"})
            ET.SubElement(c, _q("ssc", _literal(value)[0]))
        if values:
            own_sets[comp] = f"resources/{name}_{comp}.ssv"
            binding = ET.SubElement(ET.SubElement(el, _q("ssd", "ParameterBindings")), _q("ssd", "ParameterBinding"),
                                    {"source": own_sets[comp]})
            binding.set("description", f"the {comp}'s parameters of the loop")
    links = ET.SubElement(system, _q("ssd", "Connections"))
    for src, dst, _, _ in connections:
        (se, sc), (de, dc) = src.split(".", 1), dst.split(".", 1)
        for comp, var, want in ((se, sc, "output"), (de, dc, "input")):
            if comp not in interfaces or (var, want) not in {(v, k) for v, k, _ in interfaces[comp]}:
                raise HgadaptError(f"the connection {src} -> {dst}: {comp}.{var} is not an {want} of the SSP's FMUs")
        ET.SubElement(links, _q("ssd", "Connection"), {"startElement": se, "startConnector": sc,
                                                       "endElement": de, "endConnector": dc})
    if target is not None:
        t = os.path.abspath(target) if str(target).endswith(".py") else str(target)
        loop = ET.SubElement(ET.SubElement(system, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                             {"type": LOOP_ANNOTATION})
        ET.SubElement(loop, "Loop", {"target": t})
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
            for comp, member in own_sets.items():
                zf.writestr(member, _xml(ssp_parameter_set({comp: parameters[comp]}, f"{name}_{comp}",
                                                          relative=True)))
            for point, values in points or ():
                zf.writestr(f"{POINTS}{point}.ssv", _xml(ssp_parameter_set(values, point)))
    return path


def sweep_points(path):
    """The run ids of the sweep points whose parameter sets the SSP at ``path`` holds (none: not a sweep's)."""
    with zipfile.ZipFile(path) as zf:
        return [n[len(POINTS):-len(".ssv")] for n in zf.namelist() if n.startswith(POINTS) and n.endswith(".ssv")]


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


def ssp_from_run(path, info, name, stop=None, points=None, target=None):
    """:func:`write_ssp` of the loop a :func:`~hgadapt.cosim.closed_loop.run_loop` ran (its ``info``).

    ``stop``: the default experiment's stop time (default the run's); ``points``: a sweep's parameter sets,
    (name, {component: {variable: value}}) each, written as they are given (:func:`loop_parameters` applied).
    """
    fmus = {k: info["paths"][k] for k in ("controller", "plant", "reference")}
    params = loop_parameters(fmus, info["parameters"], info["T"])
    extra = [(pname, loop_parameters(fmus, values, values.get("controller", {}).get("sampling_period", info["T"])))
             for pname, values in points or ()]
    return write_ssp(path, fmus, info["connections"], params, 0.0, info["stop"] if stop is None else stop,
                     info["T"], name=name, points=extra, target=target)


def sweep_ssp(path, spec, name):
    """``loop_<name>.ssp`` of a sweep (:class:`~hgadapt.cosim.sweep.SweepSpec`): the loop of its first point
    (one step of it run for the wiring) bound to that point's parameter set, and one ``.ssv`` per point
    (``resources/points/<run_id>.ssv``).  Refused when a point has measurement noise or a delay."""
    from .closed_loop import controller_parameters, run_loop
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
        params = {"controller": controller_parameters(ls, info["n"]), "plant": {"y0": float(ls.y0), **ls.plant},
                  "reference": dict(ls.reference)}
        params["controller"]["sampling_period"] = float(r["T"])
        points.append((r["run_id"], params))
    return ssp_from_run(path, info, name, stop=spec.stop, points=points, target=spec.target)


# ------------------------------------------------------------------ reading an SSP as the loop

LOOP_ANNOTATION = "org.hgadapt.loop"
CONTROLLER_INPUTS = ("y", "yr")
CONTROLLER_OUTPUTS = ("u", "v", "theta_hat_1")
CONTROLLER_PARAMETERS = ("epsilon", "observer_method", "sampling_period")


class SSPLoop(dict):
    """What :func:`read_loop_ssp` found: LoopSpec keywords (a dict), and ``components`` (name -> FMU path),
    ``roles`` (controller, plant, reference -> component name)."""


def _where(member, ssp):
    return f"{member} in {ssp}"


def _extract(ssp, zf):
    """The SSP's files, extracted once into hgadapt's cache (by the archive's hash; shared by processes)."""
    import hashlib
    from ..native.compiler import cache_root
    with open(ssp, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()[:16]
    folder = os.path.join(cache_root(), "ssp", digest)
    if not os.path.isfile(os.path.join(folder, ".complete")):
        os.makedirs(folder, exist_ok=True)
        zf.extractall(folder)
        open(os.path.join(folder, ".complete"), "w").close()
    return folder


def _parse(zf, member, ssp, schema):
    from lxml import etree
    import fmpy.ssp.ssd as fmpy_ssd
    try:
        data = zf.read(member)
    except KeyError:
        raise HgadaptError(f"{ssp}: it has no {member} (an SSP file holds SystemStructure.ssd and the files it names)") \
            from None
    try:
        doc = etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise HgadaptError(f"{_where(member, ssp)} is not well-formed XML: {exc}") from None
    xsd = etree.XMLSchema(file=os.path.join(os.path.dirname(fmpy_ssd.__file__), "schema", schema))
    if not xsd.validate(doc):
        e = xsd.error_log[0]
        raise HgadaptError(f"{_where(member, ssp)} does not follow the SSP 1.0 schema ({schema}): line {e.line}: "
                           f"{e.message}")
    return ET.fromstring(data)


def _value(typ, text, where):
    try:
        if typ == "Real":
            return float(text)
        if typ == "Integer":
            return int(text)
        if typ == "Boolean":
            if text not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text in ("true", "1")
    except ValueError:
        raise HgadaptError(f"{where}: {text!r} is not a {typ} value") from None
    return text


def _parameter_sets(zf, ssp, element, prefix_of):
    """The parameters an element's ParameterBindings give: [(full name 'comp.var', value, where)]."""
    out = []
    for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        prefix = b.get("prefix", prefix_of)
        sets = []
        if b.get("source"):
            member = b.get("source")
            sets.append((member, _parse(zf, member, ssp, "SystemStructureParameterValues.xsd")))
        for inline in b.findall("ssd:ParameterValues/ssv:ParameterSet", NS):
            sets.append(("SystemStructure.ssd", inline))
        for member, ps in sets:
            for p in ps.findall("ssv:Parameters/ssv:Parameter", NS):
                name = prefix + p.get("name")
                child = p[0]
                typ = child.tag.split("}")[1]
                where = f"parameter {p.get('name')!r} in {_where(member, ssp)}"
                out.append((name, _value(typ, child.get("value"), where), where))
    return out


def read_loop_ssp(ssp):
    """An SSP file as the loop to run: :class:`SSPLoop`, LoopSpec keywords.

    Every component must be an FMU in the archive; every connector must be a variable of its FMU with the
    same causality and type; every connection must join an output connector to an input connector.  The
    controller is the component with hgadapt's controller interface (inputs y, yr; outputs u, v,
    theta_hat_1; parameters epsilon, observer_method, sampling_period); the plant is what feeds its y and
    takes its u, the reference what feeds its yr (and yr_d1 ..).  The plant's outputs connected to the
    controller's y_d1 .. make the loop state feedback.  The parameter sets bound to the system
    (``comp.var`` names) and to components (``var`` names) are applied: the controller's epsilon,
    sampling_period and observer_method as epsilon, T and method, the rest as FMU parameters.  The default
    experiment gives the stop time and the step (its ``org.hgadapt.experiment`` annotation; else the
    controller's sampling_period, else its FMU's step).  A plant that declares no output dependencies
    but has no direct feedthrough says so in its annotation ``org.hgadapt.loop``,
    ``<Plant yDependsOnU="false"/>`` (else the master refuses the algebraic loop).  The design is the catalogue example the controller
    FMU was built for (its model identifier), or the one the system's ``org.hgadapt.loop`` annotation names.

    Raises
    ------
    HgadaptError
        Naming the element and the file: not a ZIP archive, invalid XML or not the SSP schema, a component
        that is not an FMU or whose FMU is missing, a connector of the wrong type or causality, a
        connection to an unknown connector, a parameter an FMU does not have, no controller.
    """
    from fmpy import read_model_description
    ssp = str(ssp)
    if not os.path.isfile(ssp):
        raise HgadaptError(f"{ssp}: no such SSP file")
    try:
        zf = zipfile.ZipFile(ssp)
    except (zipfile.BadZipFile, OSError):
        raise HgadaptError(f"{ssp} is not an SSP file (not a ZIP archive)") from None
    with zf:
        root = _parse(zf, "SystemStructure.ssd", ssp, "SystemStructureDescription.xsd")
        where_ssd = _where("SystemStructure.ssd", ssp)
        system = root.find("ssd:System", NS)
        names = set(zf.namelist())
        comps = system.findall("ssd:Elements/ssd:Component", NS)
        if system.findall("ssd:Elements/ssd:System", NS):
            raise HgadaptError(f"{where_ssd}: a nested System; hgadapt runs one flat system of FMUs")
        folder = _extract(ssp, zf)
        fmus, variables, connectors = {}, {}, {}
        for c in comps:
            name, typ = c.get("name"), c.get("type", "application/x-fmu-sharedlibrary")
            if typ != "application/x-fmu-sharedlibrary":
                raise HgadaptError(f"component {name!r} in {where_ssd} is not an FMU (type {typ}); hgadapt runs "
                                   "systems of co-simulation FMUs")
            source = c.get("source")
            if source not in names:
                raise HgadaptError(f"component {name!r} in {where_ssd}: its FMU {source} is not in the SSP file")
            path = os.path.join(folder, source)
            try:
                md = read_model_description(path)
            except Exception as exc:
                raise HgadaptError(f"component {name!r} in {where_ssd}: {source} is not a readable FMU ({exc})") \
                    from None
            if md.coSimulation is None:
                raise HgadaptError(f"component {name!r} in {where_ssd}: {source} is not a co-simulation FMU")
            fmus[name] = path
            variables[name] = {v.name: v for v in md.modelVariables}
            for k in c.findall("ssd:Connectors/ssd:Connector", NS):
                cname, kind = k.get("name"), k.get("kind")
                what = f"connector '{name}.{cname}' in {where_ssd}"
                var = variables[name].get(cname)
                if var is None:
                    raise HgadaptError(f"{what}: {os.path.basename(source)} has no variable {cname!r}")
                if kind in ("input", "output", "parameter") and var.causality != kind:
                    raise HgadaptError(f"{what}: kind {kind}, but {cname} is an {var.causality} of "
                                       f"{os.path.basename(source)}")
                if len(k):
                    ctype = k[0].tag.split("}")[1]
                    vtype = _SSC_TYPE.get(var.type, var.type)
                    if ctype != vtype:
                        raise HgadaptError(f"{what}: type ssc:{ctype}, but {cname} is a {vtype} variable of "
                                           f"{os.path.basename(source)}")
                connectors[(name, cname)] = kind
        links = []
        for link in system.findall("ssd:Connections/ssd:Connection", NS):
            a = (link.get("startElement"), link.get("startConnector"))
            b = (link.get("endElement"), link.get("endConnector"))
            what = f"connection {a[0]}.{a[1]} -> {b[0]}.{b[1]} in {where_ssd}"
            for end, want in ((a, "output"), (b, "input")):
                if end[0] not in fmus:
                    raise HgadaptError(f"{what}: no component {end[0]!r} (the system's own connectors are not "
                                       "supported)")
                if end not in connectors:
                    raise HgadaptError(f"{what}: {end[0]} has no connector {end[1]!r}")
                if connectors[end] != want:
                    raise HgadaptError(f"{what}: {end[0]}.{end[1]} is an {connectors[end]}, the connection needs "
                                       f"an {want}")
            if link.find("ssc:LinearTransformation", NS) is not None or \
                    link.find("ssd:LinearTransformation", NS) is not None:
                raise HgadaptError(f"{what}: a transformation on a connection is not supported")
            links.append((a, b))
        # the controller, by its interface
        def is_controller(n):
            v = variables[n]
            return (all(v.get(x) is not None and v[x].causality == "input" for x in CONTROLLER_INPUTS)
                    and all(v.get(x) is not None and v[x].causality == "output" for x in CONTROLLER_OUTPUTS)
                    and all(v.get(x) is not None and v[x].causality == "parameter" for x in CONTROLLER_PARAMETERS))
        ctrls = [n for n in fmus if is_controller(n)]
        if len(ctrls) != 1:
            raise HgadaptError(f"{where_ssd}: {'no component' if not ctrls else 'more than one component'} has "
                               "hgadapt's controller interface (inputs y, yr, yr_d1 ..; outputs u, v, theta_hat_*; "
                               f"parameters {', '.join(CONTROLLER_PARAMETERS)})"
                               + (f": {', '.join(ctrls)}" if ctrls else ""))
        ctrl = ctrls[0]
        feeds = {b[1]: a for a, b in links if b[0] == ctrl}          # controller input -> (comp, output)
        takes = [b for a, b in links if a == (ctrl, "u")]
        if "y" not in feeds or not takes:
            raise HgadaptError(f"{where_ssd}: the controller {ctrl!r} must take y from the plant and give u to it "
                               "(connections plant.<y> -> controller.y and controller.u -> plant.<u>)")
        plant, y_name = feeds["y"]
        if [b for b in takes if b[0] != plant] or len(takes) != 1:
            raise HgadaptError(f"{where_ssd}: controller.u must feed exactly one input of the plant {plant!r}")
        u_name = takes[0][1]
        n = len([v for v in variables[ctrl] if v.startswith("yr")]) - 1
        yr_names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
        missing = [x for x in yr_names if x not in feeds]
        if missing or len({feeds[x][0] for x in yr_names}) != 1:
            raise HgadaptError(f"{where_ssd}: the controller's {', '.join(missing or yr_names)} must all come from one "
                               "reference component")
        reference = feeds["yr"][0]
        if reference == plant:
            raise HgadaptError(f"{where_ssd}: the plant {plant!r} cannot also be the reference")
        yd = [feeds[f"y_d{k}"] for k in range(1, n) if f"y_d{k}" in feeds]
        if yd and (len(yd) != n - 1 or {c for c, _ in yd} != {plant}):
            raise HgadaptError(f"{where_ssd}: state feedback takes y_d1 .. y_d{n - 1} of the controller all from "
                               f"the plant {plant!r}")
        extra = sorted(set(fmus) - {ctrl, plant, reference})
        if extra:
            raise HgadaptError(f"{where_ssd}: components {', '.join(extra)} are not part of hgadapt's loop "
                               "(a controller, a plant, a reference)")
        others = [(a, b) for a, b in links if not (b[0] == ctrl or a == (ctrl, "u"))]
        if others:
            (a, b) = others[0]
            raise HgadaptError(f"connection {a[0]}.{a[1]} -> {b[0]}.{b[1]} in {where_ssd}: hgadapt's loop connects "
                               "the controller to the plant and the reference only")
        # parameters
        given = [(n2, v, w) for n2, v, w in _parameter_sets(zf, ssp, system, "")]
        for c in comps:
            given += _parameter_sets(zf, ssp, c, c.get("name") + ".")
        params = {name: {} for name in fmus}
        for full, value, where in given:
            comp, _, var = full.partition(".")
            if comp not in fmus:
                raise HgadaptError(f"{where}: no component {comp!r} (names are component.variable)")
            v = variables[comp].get(var)
            if v is None or v.causality not in ("parameter", "input"):
                raise HgadaptError(f"{where}: the {comp} FMU ({os.path.basename(fmus[comp])}) has no parameter "
                                   f"{var!r}")
            params[comp][var] = value
        exp = root.find("ssd:DefaultExperiment", NS)
        ctrl_md = read_model_description(fmus[ctrl])
        step = None
        stop = None
        if exp is not None:
            if float(exp.get("startTime", "0")) != 0.0:
                raise HgadaptError(f"DefaultExperiment in {where_ssd}: startTime {exp.get('startTime')}: hgadapt's "
                                   "loops start at t = 0")
            stop = float(exp.get("stopTime")) if exp.get("stopTime") else None
            ann = exp.find(f"ssd:Annotations/ssc:Annotation[@type='{EXPERIMENT_ANNOTATION}']/Experiment", NS)
            if ann is not None and ann.get("stepSize"):
                step = float(ann.get("stepSize"))
        cp = params[ctrl]
        if step is None and cp.get("sampling_period"):
            step = float(cp["sampling_period"])
        target = _target_of(system, ctrl_md, where_ssd, ssp)
        plant_independent = None
        for c in comps:
            ann = c.find(f"ssd:Annotations/ssc:Annotation[@type='{LOOP_ANNOTATION}']/Plant", NS)
            if c.get("name") == plant and ann is not None and ann.get("yDependsOnU") is not None:
                if ann.get("yDependsOnU") not in ("true", "false"):
                    raise HgadaptError(f"component {plant!r} in {where_ssd}: annotation {LOOP_ANNOTATION} "
                                       f"yDependsOnU={ann.get('yDependsOnU')!r} must be true or false")
                plant_independent = ann.get("yDependsOnU") == "true"
    kw = SSPLoop(target)
    kw["controller_fmu"] = fmus[ctrl]
    if "epsilon" in cp:
        kw["epsilon"] = float(cp.pop("epsilon"))
    if "observer_method" in cp:
        kw["method"] = str(cp.pop("observer_method"))
    sp = cp.pop("sampling_period", None)
    if step is not None:
        kw["T"] = step
    if sp not in (None, 0, 0.0) and step is not None and abs(float(sp) - step) > 1e-12 * step:
        cp["sampling_period"] = float(sp)       # a controller sampling slower than the communication step
    if stop is not None:
        kw["stop"] = stop
    cp.pop("state_feedback", None)              # the connections say it (y_d1 .. connected: state feedback)
    if cp.get("allow_unstable_observer") is True:
        cp.pop("allow_unstable_observer")       # what the master sets in every run (hgadapt writes it so)
    kw["controller"] = cp
    kw["plant_fmu"] = {"path": fmus[plant], "y": y_name, "u": u_name, "parameters": params[plant]}
    if plant_independent is not None:
        kw["plant_fmu"]["y_depends_on_u"] = plant_independent
    if yd:
        kw["plant_fmu"]["y_d"] = [v for _, v in yd]
        kw["mode"] = "state"
    kw["reference_fmu"] = {"path": fmus[reference], "yr": [feeds[x][1] for x in yr_names],
                           "parameters": params[reference]}
    kw.components = fmus
    kw.roles = {"controller": ctrl, "plant": plant, "reference": reference}
    return kw


def _target_of(system, md, where, ssp):
    """{"target": ...} the design of the controller FMU: the system's org.hgadapt.loop annotation, else the
    catalogue example whose controller it is (by its model identifier)."""
    ann = system.find(f"ssd:Annotations/ssc:Annotation[@type='{LOOP_ANNOTATION}']/Loop", NS)
    if ann is not None and ann.get("target"):
        t = ann.get("target")
        if t.endswith(".py") and not os.path.isabs(t):
            t = os.path.join(os.path.dirname(os.path.abspath(ssp)), t)
        return {"target": t}
    from ..examples import EXAMPLES
    from ..staging import model_identifier
    ident = md.coSimulation.modelIdentifier
    for name in EXAMPLES:
        if ident.startswith(model_identifier("controller", name)) and \
                ident[len(model_identifier("controller", name)):] in ("", "Native", "NativeFmi3"):
            return {"target": name}
    raise HgadaptError(f"{where}: the controller FMU ({ident}) is not one of a catalogue example; name its design "
                       f"in the system's annotation {LOOP_ANNOTATION} (<Loop target=\"my_plant.py\"/>, relative to "
                       "the SSP file)")
