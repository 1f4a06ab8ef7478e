"""``hgadapt build --runtime native``: FMI 2.0 co-simulation FMUs compiled from C.

The C peer of :mod:`hgadapt.fmu.build` (pythonfmu) under the front end :mod:`hgadapt.build`;
both build from a :class:`hgadapt.staging.Prepared` target.

A native FMU holds::

    modelDescription.xml          the same variables, units, descriptions, start values,
                                  ModelStructure and capabilities as the Python FMU
                                  (it is that FMU's description, with the native
                                  model identifier, no execution tool and its sources)
    binaries/<platform>/<id>.so   (.dll, .dylib) linking only libc and libm
    sources/                      the generic C (hg_*.c), the generated hg_generated.c,
                                  the FMI 2.0 headers, buildDescription.xml

and no Python.  The modelDescription is written by instantiating the Python adapter
at build time, so the two runtimes cannot drift apart; the C reads its variables
from a table generated from that same description.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.dom import minidom
from xml.etree import ElementTree as ET

from .._files import atomic_path
from ..errors import HgadaptError
from ..staging import validation_problems
from . import codegen
from .compiler import PLATFORMS, find_compiler

__all__ = ["C_DIR", "GENERIC_SOURCES", "build_native", "traced_reference", "stage_sources", "native_file_name", "native_identifier",
           "fmi_headers_dir", "check_exports", "FMI2_FUNCTIONS"]

C_DIR = Path(__file__).parent / "c"
GENERIC_SOURCES = {"controller": ["hg_fmi2.c", "hg_linalg.c", "hg_controller.c", "hg_controller_fmu.c"],
                   "plant": ["hg_fmi2.c", "hg_plant_fmu.c"],
                   "reference": ["hg_fmi2.c", "hg_linalg.c", "hg_reference_fmu.c"]}
_HEADERS = {"controller": ["hg_linalg.h", "hg_controller.h", "hg_controller_fmu.h"],
            "plant": ["hg_plant_fmu.h"], "reference": ["hg_linalg.h", "hg_reference_fmu.h"]}


def _headers(kind):
    return ["hg_design.h", "hg_fmi2.h", "hg_fmi2_rules.h"] + _HEADERS[kind]
FMI_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
FMI2_FUNCTIONS = ("fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
                  "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
                  "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal", "fmi2GetInteger",
                  "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
                  "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
                  "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
                  "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
                  "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
                  "fmi2GetBooleanStatus", "fmi2GetStringStatus")


def native_identifier(prep, kind):
    """The model identifier of a native FMU: the Python one with ``Native`` appended."""
    return prep.class_name(kind) + "Native"


def native_file_name(prep, kind):
    """``<kind>_<name>_native.fmu``: beside the Python FMU ``<kind>_<name>.fmu``, never in its place."""
    return f"{prep.module(kind)}_native.fmu"


def fmi_headers_dir():
    """fmpy's copy of the FMI 2.0 headers (``fmpy/c-code``)."""
    try:
        import fmpy
    except ImportError:
        raise HgadaptError("the native build takes the FMI 2.0 headers from fmpy: pip install \"hgadapt[native]\"") from None
    d = Path(fmpy.__file__).parent / "c-code"
    if not all((d / h).is_file() for h in FMI_HEADERS):
        raise HgadaptError(f"fmpy's FMI 2.0 headers are missing from {d}")
    return d


def _python_description(prep, kind, folder):
    """The Python FMU's modelDescription (an Element), from its adapter instantiated at build time."""
    try:
        from ..fmu.controller import ControllerSlave
        from ..fmu.plant import PlantSlave
        from ..fmu.reference import ReferenceSlave
    except ImportError:
        raise HgadaptError("the native build reads the FMU interface from the Python adapter, which needs "
                           "pythonfmu: pip install \"hgadapt[native]\"") from None
    bases = {"controller": ControllerSlave, "plant": PlantSlave, "reference": ReferenceSlave}
    prep.stage(kind, folder)
    cls = type(prep.class_name(kind), (bases[kind],), {"data_file": f"{prep.module(kind)}.json"})
    return cls(instance_name="hgadapt-build", resources=str(folder)).to_xml()


def _generated_source(prep, kind, root, guid, identifier):
    import hgadapt
    from .trace import plant_expressions
    payload = prep.payload[kind]
    variables = codegen.variables_from_xml(root)
    plant = prep.example.plant
    if kind == "controller":
        design = dict(payload["design"], g0=plant.g0, g=list(plant.g))
        return codegen.generated_controller(
            guid=guid, identifier=identifier, default_step=payload["default_step"], variables=variables,
            design=design, omega=plant.omega, expressions=plant_expressions(plant),
            forward_euler_limit=payload["forward_euler_limit"], method=payload["method"],
            title=prep.example.title, source=_source_text(prep), version=hgadapt.__version__)
    if kind == "plant":
        return codegen.generated_plant(
            guid=guid, identifier=identifier, default_step=payload["default_step"], variables=variables,
            plant=plant, physical=prep.example.physical, title=prep.example.title, source=_source_text(prep),
            version=hgadapt.__version__)
    return codegen.generated_reference(
        guid=guid, identifier=identifier, default_step=payload["default_step"], variables=variables,
        reference=payload["reference"], title=prep.example.title, source=_source_text(prep),
        version=hgadapt.__version__, traced=traced_reference(prep))


def traced_reference(prep):
    """A user reference class's output traced into sympy (:func:`~hgadapt.native.trace.reference_expressions`),
    once per prepared target; None for hgadapt's own references.  DesignError when it cannot be traced."""
    if prep.payload["reference"]["reference"]["kind"] != "user":
        return None
    if getattr(prep, "_traced_reference", None) is None:
        from .trace import reference_expressions
        prep._traced_reference = reference_expressions(prep.example.reference, prep.example.plant.n)
    return prep._traced_reference


def _source_text(prep):
    if prep.user_file is not None:
        digest = hashlib.sha256(prep.user_file.read_bytes()).hexdigest()[:10]
        return f"the design file {prep.user_file.name} (sha256 {digest}...)"
    return f"the hgadapt catalogue entry {prep.name}"


def _description(root, identifier, guid, sources, title):
    from ..targets import native_generation_tool
    root.set("guid", guid)
    root.set("modelName", identifier)
    root.set("generationTool", native_generation_tool())
    root.set("description", f"{title}: native C FMU (hgadapt)")
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", identifier)
    cs.set("needsExecutionTool", "false")
    files = ET.SubElement(cs, "SourceFiles")
    for name in sources:
        ET.SubElement(files, "File", {"name": name})
    return root


def _build_description(identifier, sources):
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": identifier})
    fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99"})
    for name in sources:
        ET.SubElement(fs, "SourceFile", {"name": name})
    return root


def _xml_text(root):
    return minidom.parseString(ET.tostring(root)).toprettyxml(indent="  ", encoding="UTF-8")


def check_exports(binary, platform):
    """The FMI 2.0 functions a shared library of ``platform`` does not export ([] when all are there).

    Reads the binary with lief (ELF, PE and Mach-O); HgadaptError when lief is missing.
    """
    try:
        import lief
    except ImportError:
        raise HgadaptError("checking cross-compiled binaries needs lief: pip install \"hgadapt[native]\"") from None
    lief.logging.disable()        # it reports harmless gaps in zig's PE debug data on stderr
    lib = lief.parse(str(binary))
    if lib is None:
        raise HgadaptError(f"{binary} is not a shared library lief can read")
    if platform == "win64":
        names = {e.name for e in lib.get_export().entries} if lib.has_exports else set()
    else:
        names = {s.name.lstrip("_") if platform == "darwin64" else s.name for s in lib.exported_symbols}
    return [f for f in FMI2_FUNCTIONS if f not in names]


def stage_sources(prep, kind, folder, work=None):
    """Write a native FMU's ``modelDescription.xml`` and ``sources/`` into ``folder``; returns its GUID.

    The sources are the generic C of ``kind``, the generated ``hg_generated.c``, the
    FMI 2.0 headers and ``buildDescription.xml``: what a tool needs to compile the FMU.
    """
    identifier = native_identifier(prep, kind)
    sources = ["hg_generated.c"] + GENERIC_SOURCES[kind]
    headers = fmi_headers_dir()
    folder = Path(folder)
    with tempfile.TemporaryDirectory(prefix="hgadapt_describe_", dir=work) as tmp:
        root = _python_description(prep, kind, Path(tmp))
    # The GUID is a hash of what the FMU is: the same design and code give the same GUID.
    digest = hashlib.sha256(repr((prep.payload[kind], codegen.variables_from_xml(root), identifier)).encode())
    for name in GENERIC_SOURCES[kind] + _headers(kind):
        digest.update((C_DIR / name).read_bytes())
    guid = "{" + str(uuid.UUID(digest.hexdigest()[:32])) + "}"
    src = folder / "sources"
    src.mkdir(parents=True, exist_ok=True)
    for name in GENERIC_SOURCES[kind] + _headers(kind):
        shutil.copy2(C_DIR / name, src / name)
    for name in FMI_HEADERS:
        shutil.copy2(headers / name, src / name)
    (src / "hg_generated.c").write_text(_generated_source(prep, kind, root, guid, identifier))
    (src / "buildDescription.xml").write_bytes(_xml_text(_build_description(identifier, sources)))
    (folder / "modelDescription.xml").write_bytes(
        _xml_text(_description(root, identifier, guid, sources, prep.example.title)))
    return guid


def check_platforms(platforms):
    """Refuse a platform name hgadapt cannot build for (before looking for a compiler)."""
    bad = [p for p in platforms if p not in PLATFORMS]
    if bad:
        raise HgadaptError(f"unknown platform {bad[0]!r}: choose from {', '.join(PLATFORMS)}")


def build_native(prep, kind, out, platforms=("linux64",), compiler=None, validate=True):
    """Build one native FMU of a prepared target into ``out``; returns the build record.

    Parameters
    ----------
    prep : hgadapt.staging.Prepared
    kind : {"controller"}
    out : path
    platforms : sequence of {"linux64", "win64", "darwin64"}
    compiler : Compiler, optional
        Default :func:`hgadapt.native.compiler.find_compiler`.
    validate : bool
        Run ``fmpy.validate_fmu`` on the result.

    The FMU is written to a temporary file beside the target and renamed into place
    when complete: a failed compile leaves nothing half-written in ``out``.

    Raises
    ------
    HgadaptError
        No compiler (naming ``pip install "hgadapt[native]"``), a plant that cannot be
        traced, a compile error (with the compiler's message), or a binary that does
        not export the FMI functions.
    """
    if kind not in GENERIC_SOURCES:
        raise HgadaptError(f"no native {kind} FMU: choose from {', '.join(GENERIC_SOURCES)}")
    check_platforms(platforms)
    cc = compiler or find_compiler(need_cross=any(p != "linux64" for p in platforms))
    identifier = native_identifier(prep, kind)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dest = out / native_file_name(prep, kind)
    sources = ["hg_generated.c"] + GENERIC_SOURCES[kind]
    with tempfile.TemporaryDirectory(prefix="hgadapt_native_") as tmp:
        tmp = Path(tmp)
        fmu = tmp / "fmu"
        guid = stage_sources(prep, kind, fmu, work=tmp)
        src = fmu / "sources"
        binaries = {}
        for plat in platforms:
            bdir = fmu / "binaries" / plat
            bdir.mkdir(parents=True)
            binary = bdir / (identifier + PLATFORMS[plat][1])
            cc.compile([src / s for s in sources], [src], binary, platform=plat)
            for extra in bdir.iterdir():          # zig leaves .lib/.pdb beside a .dll
                if extra != binary:
                    extra.unlink()
            if plat != "linux64":
                missing = check_exports(binary, plat)
                if missing:
                    raise HgadaptError(f"the {plat} binary of {identifier} does not export {', '.join(missing)}")
            binaries[plat] = str(binary.relative_to(fmu))
        with atomic_path(dest) as partial:
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
                for path in sorted(fmu.rglob("*")):
                    if path.is_file():
                        zf.write(path, path.relative_to(fmu).as_posix())
    return {"path": str(dest), "kind": kind, "model_identifier": identifier,
            "problems": validation_problems(dest) if validate else None,
            "runtime": "native", "platforms": list(platforms), "compiler": cc.name, "guid": guid,
            "binaries": binaries}
