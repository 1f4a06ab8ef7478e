"""The FMI 3.0 model description of a native FMU, written from its FMI 2.0 one.

A native FMU of either version has the same variables (names, value references,
descriptions, units, start values, causalities, variabilities): the FMI 3.0
description is a translation of the FMI 2.0 one (which is itself the Python
adapter's, :mod:`hgadapt.native.build`), so the two cannot drift apart:

- ``Real`` is ``Float64``, ``Integer`` is ``Int32``; a ``String`` start value is a
  ``<Start value=...>`` element;
- the ``guid`` is the ``instantiationToken``;
- ``time`` is declared as the independent variable (value reference :data:`TIME_VR`);
- the ModelStructure names value references, not indices, and lists every output
  (``<Output>``) and every initial unknown (``<InitialUnknown>``) with the same
  dependencies as in FMI 2.0;
- the co-simulation capabilities are FMI 3.0's names for the same ones, with no
  event mode, no intermediate update and no early return.  Clocks are left out:
  fmpy (the host hgadapt tests with) does not run clocked co-simulation FMUs
  (see docs/hosts-and-tools.md).
"""

from __future__ import annotations

from xml.etree import ElementTree as ET

__all__ = ["fmi3_description", "FMI3_FUNCTIONS", "FMI3_HEADERS", "TYPES", "TIME_VR"]

TIME_VR = 1_000_000
"""The value reference of ``time``, the independent variable FMI 3.0 asks for (HG_TIME_VR in hg_fmi3.c:
it reads as the FMU's time and cannot be set)."""

TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
"""FMI 2.0 variable type -> FMI 3.0 element."""

FMI3_HEADERS = ["fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"]

_CS_COPY = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
            "canHandleVariableCommunicationStepSize")
_CS_RENAME = {"canGetAndSetFMUstate": "canGetAndSetFMUState", "canSerializeFMUstate": "canSerializeFMUState"}

FMI3_FUNCTIONS = (
    "fmi3GetVersion", "fmi3SetDebugLogging", "fmi3InstantiateModelExchange", "fmi3InstantiateCoSimulation",
    "fmi3InstantiateScheduledExecution", "fmi3FreeInstance", "fmi3EnterInitializationMode",
    "fmi3ExitInitializationMode", "fmi3EnterEventMode", "fmi3Terminate", "fmi3Reset", "fmi3GetFloat32",
    "fmi3GetFloat64", "fmi3GetInt8", "fmi3GetUInt8", "fmi3GetInt16", "fmi3GetUInt16", "fmi3GetInt32",
    "fmi3GetUInt32", "fmi3GetInt64", "fmi3GetUInt64", "fmi3GetBoolean", "fmi3GetString", "fmi3GetBinary",
    "fmi3GetClock", "fmi3SetFloat32", "fmi3SetFloat64", "fmi3SetInt8", "fmi3SetUInt8", "fmi3SetInt16",
    "fmi3SetUInt16", "fmi3SetInt32", "fmi3SetUInt32", "fmi3SetInt64", "fmi3SetUInt64", "fmi3SetBoolean",
    "fmi3SetString", "fmi3SetBinary", "fmi3SetClock", "fmi3GetNumberOfVariableDependencies",
    "fmi3GetVariableDependencies", "fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
    "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState",
    "fmi3GetDirectionalDerivative", "fmi3GetAdjointDerivative", "fmi3EnterConfigurationMode",
    "fmi3ExitConfigurationMode", "fmi3GetIntervalDecimal", "fmi3GetIntervalFraction", "fmi3GetShiftDecimal",
    "fmi3GetShiftFraction", "fmi3SetIntervalDecimal", "fmi3SetIntervalFraction", "fmi3SetShiftDecimal",
    "fmi3SetShiftFraction", "fmi3EvaluateDiscreteStates", "fmi3UpdateDiscreteStates",
    "fmi3EnterContinuousTimeMode", "fmi3CompletedIntegratorStep", "fmi3SetTime", "fmi3SetContinuousStates",
    "fmi3GetContinuousStateDerivatives", "fmi3GetEventIndicators", "fmi3GetContinuousStates",
    "fmi3GetNominalsOfContinuousStates", "fmi3GetNumberOfEventIndicators", "fmi3GetNumberOfContinuousStates",
    "fmi3EnterStepMode", "fmi3GetOutputDerivatives", "fmi3DoStep", "fmi3ActivateModelPartition")
"""What an FMI 3.0 binary exports (every function of fmi3Functions.h)."""


def _vr_list(text, vr_of_index):
    return " ".join(str(vr_of_index[int(i)]) for i in text.split())


def fmi3_description(root2, token):
    """The FMI 3.0 ``fmiModelDescription`` (an Element) of the FMI 2.0 one ``root2``, with ``token``.

    Parameters
    ----------
    root2 : xml.etree.ElementTree.Element
        A native FMU's FMI 2.0 description (as :func:`hgadapt.native.build.stage_sources` writes it,
        without SourceFiles: FMI 3.0 lists the sources in ``sources/buildDescription.xml`` only).
    token : str
        The instantiation token.
    """
    keep = ("modelName", "description", "author", "version", "copyright", "license", "generationTool",
            "generationDateAndTime", "variableNamingConvention")
    attrs = {"fmiVersion": "3.0"}
    attrs.update({k: root2.get(k) for k in keep if root2.get(k) is not None})
    attrs["instantiationToken"] = token
    root = ET.Element("fmiModelDescription", attrs)
    cs2 = root2.find("CoSimulation")
    cs = {k: cs2.get(k) for k in _CS_COPY if cs2.get(k) is not None}
    cs.update({new: cs2.get(old) for old, new in _CS_RENAME.items() if cs2.get(old) is not None})
    cs.update({"hasEventMode": "false", "providesIntermediateUpdate": "false",
               "canReturnEarlyAfterIntermediateUpdate": "false", "maxOutputDerivativeOrder": "0"})
    ET.SubElement(root, "CoSimulation", cs)
    units = root2.find("UnitDefinitions")
    if units is not None:
        root.append(units)
    cats = root2.find("LogCategories")
    if cats is not None:
        out = ET.SubElement(root, "LogCategories")
        for c in cats:
            ET.SubElement(out, "Category", {"name": c.get("name"),
                                            "description": (c.get("description") or "").replace("fmi2", "fmi3")})
    exp = root2.find("DefaultExperiment")
    if exp is not None:
        root.append(exp)
    variables = ET.SubElement(root, "ModelVariables")
    time = {"name": "time", "valueReference": str(TIME_VR), "causality": "independent", "variability": "continuous",
            "description": "simulation time"}
    if units is not None and any(u.get("name") == "s" for u in units):
        time["unit"] = "s"
    ET.SubElement(variables, "Float64", time)
    vr_of_index = {}
    for i, sv in enumerate(root2.find("ModelVariables"), start=1):
        child = sv[0]
        vr_of_index[i] = sv.get("valueReference")
        a = {k: v for k, v in sv.attrib.items()}
        start = child.get("start")
        a.update({k: v for k, v in child.attrib.items() if k != "start" and k != "declaredType"})
        tag = TYPES[child.tag]
        if start is not None and tag != "String":
            a["start"] = start
        var = ET.SubElement(variables, tag, a)
        if start is not None and tag == "String":
            ET.SubElement(var, "Start", {"value": start})
    structure = ET.SubElement(root, "ModelStructure")
    ms = root2.find("ModelStructure")
    for group, tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        for u in ms.findall(f"{group}/Unknown"):
            a = {"valueReference": vr_of_index[int(u.get("index"))]}
            if u.get("dependencies") is not None:
                a["dependencies"] = _vr_list(u.get("dependencies"), vr_of_index)
            if u.get("dependenciesKind") is not None:
                a["dependenciesKind"] = u.get("dependenciesKind")
            ET.SubElement(structure, tag, a)
    return root
