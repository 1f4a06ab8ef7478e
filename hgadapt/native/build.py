"""``hgadapt build --runtime native``: FMI 2.0 and FMI 3.0 co-simulation FMUs compiled from C.

The C peer of :mod:`hgadapt.fmu.build` (pythonfmu) under the front end :mod:`hgadapt.build`;
both build from a :class:`hgadapt.staging.Prepared` target.

A native FMU holds::

    modelDescription.xml          the same variables, units, descriptions, start values,
                                  ModelStructure and capabilities as the Python FMU
                                  (it is that FMU's description, with the native
                                  model identifier, no execution tool and its sources)
    binaries/<platform>/<id>.so   (.dll, .dylib) linking only libc and libm
    sources/                      the generic C (hg_*.c), the generated hg_generated.c,
                                  the FMI headers, buildDescription.xml

and no Python.  ``fmi_version = 3`` (``hgadapt build --fmi-version 3``) builds the FMI 3.0
FMU of the same model from the same C: ``<kind>_<name>_native_fmi3.fmu``, whose glue
``hg_fmi3.c`` runs ``hg_fmi2.c``'s checks and calling sequence under the fmi3* functions,
with the description translated by :mod:`hgadapt.native.fmi3` (the GUID becomes the
instantiation token).  The modelDescription is written by instantiating the Python adapter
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
           "fmi_headers_dir", "check_exports", "FMI2_FUNCTIONS", "FMI_VERSIONS", "check_fmi_version",
           "generic_sources"]

C_DIR = Path(__file__).parent / "c"
GENERIC_SOURCES = {"controller": ["hg_fmi2.c", "hg_linalg.c", "hg_controller.c", "hg_controller_fmu.c"],
                   "plant": ["hg_fmi2.c", "hg_plant_fmu.c"],
                   "reference": ["hg_fmi2.c", "hg_linalg.c", "hg_reference_fmu.c"]}
_HEADERS = {"controller": ["hg_linalg.h", "hg_controller.h", "hg_controller_fmu.h"],
            "plant": ["hg_plant_fmu.h"], "reference": ["hg_linalg.h", "hg_reference_fmu.h"]}


FMI3_PLATFORMS = {"linux64": "x86_64-linux", "win64": "x86_64-windows", "darwin64": "x86_64-darwin"}
"""hgadapt's platform names (FMI 2.0's binaries folders) -> FMI 3.0's platform tuples (its folders)."""

FMI_VERSIONS = (2, 3)
"""The FMI versions a native FMU is built for."""


def check_fmi_version(version):
    """``version`` as an int (2 or 3); HgadaptError naming the allowed values otherwise."""
    text = str(version).strip()
    if text not in {str(v) for v in FMI_VERSIONS}:
        raise HgadaptError(f"unknown FMI version {version!r}: choose from {', '.join(map(str, FMI_VERSIONS))}")
    return int(text)


def generic_sources(kind, fmi_version=2):
    """The generic C files compiled into a native FMU of ``kind`` (hg_fmi3.c includes hg_fmi2.c)."""
    if fmi_version == 3:
        return ["hg_fmi3.c" if name == "hg_fmi2.c" else name for name in GENERIC_SOURCES[kind]]
    return list(GENERIC_SOURCES[kind])


def _headers(kind, fmi_version=2):
    # included by hg_fmi3.c, not compiled on its own; the FMI 3.0 standard headers through hg_fmi2.h
    extra = ["hg_fmi2.c", "hg_fmi3_headers.h"] if fmi_version == 3 else []
    return ["hg_design.h", "hg_fmi2.h", "hg_fmi2_rules.h"] + _HEADERS[kind] + extra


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


def _real_flags(kind, real_flags):
    return bool(real_flags) and kind == "controller"


def native_identifier(prep, kind, fmi_version=2, real_flags=False):
    """The model identifier of a native FMU: the Python one with ``Native`` appended, then ``RealFlags``
    (a controller built with ``real_flags``) and ``Fmi3`` (FMI 3.0)."""
    return (prep.class_name(kind) + "Native" + ("RealFlags" if _real_flags(kind, real_flags) else "")
            + ("Fmi3" if fmi_version == 3 else ""))


def native_file_name(prep, kind, fmi_version=2, real_flags=False):
    """``<kind>_<name>_native.fmu``, with ``_realflags`` (a controller built with ``real_flags``) and
    ``_fmi3`` (FMI 3.0) before ``.fmu``: beside the Python FMU ``<kind>_<name>.fmu``, never in its place."""
    return (f"{prep.module(kind)}_native{'_realflags' if _real_flags(kind, real_flags) else ''}"
            f"{'_fmi3' if fmi_version == 3 else ''}.fmu")


REAL_FLAG_TYPES = ("Boolean", "Integer")


def real_flag_outputs(root):
    """The controller's Boolean and Integer outputs made Real outputs, in place (``real_flags``): the flags
    read 1.0 or 0.0, ``invalid_samples`` the count as a number; for masters that read every output as Real."""
    for sv in root.find("ModelVariables"):
        child = sv[0]
        if sv.get("causality") == "output" and child.tag in REAL_FLAG_TYPES:
            what = "1.0 true, 0.0 false" if child.tag == "Boolean" else "a whole number"
            sv.set("description", f"{sv.get('description', '')} (a Real output: {what})".strip())
            child.tag = "Real"
    return root


def fmi_headers_dir():
    """fmpy's copy of the FMI 2.0 and 3.0 headers (``fmpy/c-code``)."""
    try:
        import fmpy
    except ImportError:
        raise HgadaptError("the native build takes the FMI 2.0 headers from fmpy: pip install \"hgadapt[native]\"") from None
    d = Path(fmpy.__file__).parent / "c-code"
    from .fmi3 import FMI3_HEADERS
    if not all((d / h).is_file() for h in FMI_HEADERS + FMI3_HEADERS):
        raise HgadaptError(f"fmpy's FMI headers are missing from {d}")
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


def _description(root, identifier, guid, sources, title, fmi_version=2):
    from ..targets import native_generation_tool
    root.set("guid", guid)
    root.set("modelName", identifier)
    root.set("generationTool", native_generation_tool())
    root.set("description", f"{title}: native C FMU (hgadapt)")
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", identifier)
    cs.set("needsExecutionTool", "false")
    if fmi_version == 3:                    # FMI 3.0 lists the sources in buildDescription.xml only
        from .fmi3 import fmi3_description
        return fmi3_description(root, guid)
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


def check_exports(binary, platform, fmi_version=2):
    """The FMI functions (of ``fmi_version``) a shared library of ``platform`` does not export ([] when all are there).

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
    from .fmi3 import FMI3_FUNCTIONS
    return [f for f in (FMI3_FUNCTIONS if fmi_version == 3 else FMI2_FUNCTIONS) if f not in names]


def stage_sources(prep, kind, folder, work=None, fmi_version=2, real_flags=False):
    """Write a native FMU's ``modelDescription.xml`` and ``sources/`` into ``folder``; returns its GUID
    (FMI 3.0: its instantiation token).  ``real_flags``: a controller's Boolean and Integer outputs are
    Real ones (:func:`real_flag_outputs`).

    The sources are the generic C of ``kind``, the generated ``hg_generated.c``, the
    FMI headers and ``buildDescription.xml``: what a tool needs to compile the FMU.
    The FMI 3.0 token is not the FMI 2.0 GUID (its hash covers the version too), so a
    state saved by one version is refused by the other.
    """
    from .fmi3 import FMI3_HEADERS
    identifier = native_identifier(prep, kind, fmi_version, real_flags)
    compiled = generic_sources(kind, fmi_version)
    sources = ["hg_generated.c"] + compiled
    headers = fmi_headers_dir()
    folder = Path(folder)
    with tempfile.TemporaryDirectory(prefix="hgadapt_describe_", dir=work) as tmp:
        root = _python_description(prep, kind, Path(tmp))
    if _real_flags(kind, real_flags):
        real_flag_outputs(root)
    # The GUID is a hash of what the FMU is: the same design and code give the same GUID.
    digest = hashlib.sha256(repr((prep.payload[kind], codegen.variables_from_xml(root), identifier)).encode())
    for name in compiled + _headers(kind, fmi_version):
        digest.update((C_DIR / name).read_bytes())
    guid = "{" + str(uuid.UUID(digest.hexdigest()[:32])) + "}"
    src = folder / "sources"
    src.mkdir(parents=True, exist_ok=True)
    for name in compiled + _headers(kind, fmi_version):
        shutil.copy2(C_DIR / name, src / name)
    for name in FMI_HEADERS + (FMI3_HEADERS if fmi_version == 3 else []):
        shutil.copy2(headers / name, src / name)
    (src / "hg_generated.c").write_text(_generated_source(prep, kind, root, guid, identifier))
    (src / "buildDescription.xml").write_bytes(_xml_text(_build_description(identifier, sources)))
    (folder / "modelDescription.xml").write_bytes(
        _xml_text(_description(root, identifier, guid, sources, prep.example.title, fmi_version)))
    return guid


def check_platforms(platforms):
    """Refuse a platform name hgadapt cannot build for (before looking for a compiler)."""
    bad = [p for p in platforms if p not in PLATFORMS]
    if bad:
        raise HgadaptError(f"unknown platform {bad[0]!r}: choose from {', '.join(PLATFORMS)}")


def build_native(prep, kind, out, platforms=("linux64",), compiler=None, validate=True, fmi_version=2,
                 real_flags=False):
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
    fmi_version : {2, 3}
        FMI 2.0 (``<kind>_<name>_native.fmu``) or FMI 3.0 (``<kind>_<name>_native_fmi3.fmu``).
    real_flags : bool
        A controller with its Boolean and Integer outputs as Real outputs (``..._native_realflags.fmu``),
        for masters that read every output as Real; the other kinds are as without it.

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
    fmi_version = check_fmi_version(fmi_version)
    cc = compiler or find_compiler(need_cross=any(p != "linux64" for p in platforms))
    identifier = native_identifier(prep, kind, fmi_version, real_flags)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dest = out / native_file_name(prep, kind, fmi_version, real_flags)
    sources = ["hg_generated.c"] + generic_sources(kind, fmi_version)
    with tempfile.TemporaryDirectory(prefix="hgadapt_native_") as tmp:
        tmp = Path(tmp)
        fmu = tmp / "fmu"
        guid = stage_sources(prep, kind, fmu, work=tmp, fmi_version=fmi_version, real_flags=real_flags)
        src = fmu / "sources"
        binaries = {}
        for plat in platforms:
            bdir = fmu / "binaries" / (FMI3_PLATFORMS[plat] if fmi_version == 3 else plat)
            bdir.mkdir(parents=True)
            binary = bdir / (identifier + PLATFORMS[plat][1])
            cc.compile([src / s for s in sources], [src], binary, platform=plat)
            for extra in bdir.iterdir():          # zig leaves .lib/.pdb beside a .dll
                if extra != binary:
                    extra.unlink()
            if plat != "linux64":
                missing = check_exports(binary, plat, fmi_version)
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
            "binaries": binaries, "fmi_version": fmi_version, "real_flags": _real_flags(kind, real_flags)}
