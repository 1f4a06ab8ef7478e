"""The status shim of the pythonfmu FMUs: ``hgadapt/native/c/hg_pyshim.c`` in front of pythonfmu's binary.

pythonfmu 0.7.0's binary answers a call the Python slave refused (logged with status
Error) with ``fmi2OK``, never checks the GUID, forwards messages only while the host's
debug logging is on, and trusts every pointer and the calling sequence.
:func:`shim_fmu` rewrites a built pythonfmu FMU so that
``binaries/<platform>/<identifier>.<ext>`` is the shim and pythonfmu's binary lies beside
it as ``<identifier>_pythonfmu.<ext>``; the shim answers as the native FMUs do (see the C
file).

The shim is one binary for every FMU: it takes the model identifier from its own file
name and, at ``fmi2Instantiate``, the GUID from ``resources/hgadapt_shim_guid.txt``, which
:func:`shim_fmu` writes from ``modelDescription.xml`` (a host need not unzip that file
beside the resources: fmpy's ``simulate_fmu`` does not).  So the shim is compiled once per
platform, compiler and shim source, and kept in
``<cache>/pyshim/`` (:func:`hgadapt.native.compiler.cache_root`: ``$HGADAPT_CACHE_DIR``,
``$XDG_CACHE_HOME/hgadapt`` or ``~/.cache/hgadapt``); an entry is written whole, under a
temporary name, and renamed into place, so builds running side by side never read half a
binary.

Per platform pythonfmu ships (linux64 and win64):

- linux64 is compiled with the compiler :func:`hgadapt.native.compiler.find_compiler`
  finds (``cc`` or zig); win64 (and darwin64, had pythonfmu a binary for it) only with
  zig, and its exports are checked with lief;
- a platform that cannot be shimmed while another can (win64 without zig) is **dropped**
  from the FMU: the FMU then answers the same way on every platform it has a binary for,
  and the build's note says which platform was dropped and how to keep it;
- with no C compiler at all (or no fmpy, whose copy of the FMI 2.0 headers the shim is
  compiled with) the FMU is left as pythonfmu built it (every platform unshimmed) and the
  note says so: the Python runtime is the one for machines without a C compiler, so this
  does not refuse to build.

The FMU is rewritten into a temporary file beside it and renamed into place;
``modelDescription.xml`` and every other entry are copied unchanged (the GUID file is the
one entry added).
"""

from __future__ import annotations

import os
import re
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import HgadaptError
from .compiler import FLAGS, PLATFORMS, _zig, cache_root, compile_once, content_key, find_compiler
from .compiler import compiler_identity as _compiler_identity

__all__ = ["shim_fmu", "compile_shim", "shim_cache_dir", "unshimmed_copy", "SHIM_SOURCE", "SHIM_HEADERS",
           "REAL_SUFFIX", "GUID_FILE"]

SHIM_SOURCE = Path(__file__).parent / "c" / "hg_pyshim.c"
SHIM_HEADERS = [Path(__file__).parent / "c" / "hg_fmi2_rules.h"]
REAL_SUFFIX = "_pythonfmu"          # pythonfmu's binary: <identifier>_pythonfmu.<ext>
GUID_FILE = "resources/hgadapt_shim_guid.txt"   # the GUID, which the shim reads when it runs
_GUID = re.compile(r"^[^\x00-\x1f]{1,255}$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,200}$")


def _read_description(zf):
    text = zf.read("modelDescription.xml").decode("utf-8")
    guid = re.search(r'\sguid="([^"]*)"', text)
    ident = re.search(r'<CoSimulation[^>]*\smodelIdentifier="([^"]*)"', text)
    if not guid or not ident:
        raise HgadaptError("modelDescription.xml has no guid or no CoSimulation modelIdentifier")
    return guid.group(1), ident.group(1)


def shim_sources():
    """What compiling the shim needs besides its C file: the FMI 2.0 headers' folder."""
    from .build import fmi_headers_dir
    return fmi_headers_dir()


def shim_cache_dir():
    """The folder of the compiled shims (``<cache>/pyshim``)."""
    return Path(cache_root()) / "pyshim"


def _compiler_for(platform, default):
    """The compiler for ``platform`` (None: none can build it here)."""
    if platform == "linux64":
        return default
    if default is not None and default.zig:
        return default
    return _zig()


def _shim_key(platform, compiler, headers):
    return content_key((platform, _compiler_identity(compiler.argv, compiler.zig), " ".join(FLAGS)),
                       [SHIM_SOURCE] + SHIM_HEADERS + sorted(Path(headers).glob("fmi2*.h")))[:20]


def compile_shim(platform, compiler):
    """The shim for ``platform``, compiled by ``compiler``: its path in the cache (compiled if not there).

    Off linux64 (and with zig) the binary's FMI 2.0 exports are checked with lief before
    it enters the cache.

    Raises
    ------
    HgadaptError
        When the compiler fails, or the binary lacks an FMI 2.0 export.
    """
    from .build import check_exports
    headers = shim_sources()
    suffix = PLATFORMS[platform][1]
    folder = shim_cache_dir()
    path = folder / f"hg_pyshim-{platform}-{_shim_key(platform, compiler, headers)}{suffix}"

    def exports(built):
        if platform != "linux64" or compiler.zig:
            missing = check_exports(built, platform)
            if missing:
                raise HgadaptError(f"the {platform} status shim does not export {', '.join(missing)}")

    extra = ["-ldl"] if platform == "linux64" else []   # dlopen, dladdr: libdl before glibc 2.34
    return compile_once(compiler, [SHIM_SOURCE], [headers, SHIM_HEADERS[0].parent], path, platform=platform,
                        extra=extra, check=exports)


def shim_fmu(path, compiler=None):
    """Put the status shim in front of pythonfmu's binaries in the FMU at ``path`` (rewritten in place).

    Returns
    -------
    dict
        ``shimmed`` (platforms now shimmed), ``dropped`` (platforms removed because they
        could not be shimmed while another was), ``compiler`` (its name, or None) and
        ``note`` (one line for the build's output when something was not shimmed, else None).

    Raises
    ------
    HgadaptError
        When the FMU is not a pythonfmu FMU, or a compiler is there and fails.
    """
    path = Path(path)
    with zipfile.ZipFile(path) as zf:
        guid, ident = _read_description(zf)
        names = zf.namelist()
    present = {}
    for plat, (_, suffix) in PLATFORMS.items():
        entry = f"binaries/{plat}/{ident}{suffix}"
        if entry in names:
            present[plat] = entry
    if not present:
        raise HgadaptError(f"{path} has no binaries/<platform>/{ident}.* to shim")
    if not _IDENT.match(ident):
        raise HgadaptError(f"the model identifier {ident!r} of {path} is not a C identifier")
    if not _GUID.match(guid):
        raise HgadaptError(f"the GUID {guid!r} of {path} is empty, too long or has control characters")
    if any(n.endswith(REAL_SUFFIX + PLATFORMS[p][1]) for p in present for n in names):
        raise HgadaptError(f"{path} is shimmed already")
    missing = None
    try:
        default = compiler or find_compiler()
    except HgadaptError:
        missing = "no C compiler"
    try:
        shim_sources()                 # the FMI 2.0 headers come with fmpy, which [fmu] alone lacks
    except HgadaptError:
        missing = missing or "no FMI 2.0 headers (fmpy)"
    if missing:
        return {"shimmed": [], "dropped": [], "compiler": None,
                "note": (f"{missing}: the Python FMUs have no status shim, so a refused call returns fmi2OK "
                         "with its Error logged and a wrong GUID is not refused (pip install \"hgadapt[native]\" "
                         "for the shim)")}
    chosen = {plat: _compiler_for(plat, default) for plat in present}
    shimmed = [p for p in present if chosen[p] is not None]
    dropped = [p for p in present if chosen[p] is None]
    if not shimmed:                    # dropping every binary would leave no FMU at all
        raise HgadaptError(f"{path}: no compiler here builds for its platforms ({', '.join(present)})")
    partial = path.with_name(path.name + ".part")
    # One binary for every FMU, compiled once and cached; when not cached yet, the compilers run
    # side by side (zig's win64 build is the slow one).
    with ThreadPoolExecutor(max_workers=len(shimmed)) as pool:
        jobs = {plat: pool.submit(compile_shim, plat, chosen[plat]) for plat in shimmed}
        built = {plat: job.result() for plat, job in jobs.items()}
    try:
        with zipfile.ZipFile(path) as src, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                plat = next((p for p, e in present.items() if e == info.filename), None)
                if plat in dropped or info.filename == GUID_FILE:
                    continue
                data = src.read(info.filename)
                if plat is None:
                    dst.writestr(info, data)
                    continue
                real = zipfile.ZipInfo(f"binaries/{plat}/{ident}{REAL_SUFFIX}{PLATFORMS[plat][1]}",
                                       info.date_time)
                real.compress_type, real.external_attr = info.compress_type, info.external_attr
                dst.writestr(real, data)
                shim = zipfile.ZipInfo(info.filename, info.date_time)
                shim.compress_type, shim.external_attr = zipfile.ZIP_DEFLATED, info.external_attr
                dst.writestr(shim, built[plat].read_bytes())
            dst.writestr(GUID_FILE, guid + "\n")
        os.replace(partial, path)
    finally:
        if partial.exists():
            partial.unlink()
    note = None
    if dropped:
        note = (f"the Python FMUs have no {', '.join(dropped)} binary: its status shim needs the zig compiler "
                f"(pip install \"hgadapt[native]\"); they run on {', '.join(shimmed)} only")
    return {"shimmed": shimmed, "dropped": dropped, "compiler": default.name, "note": note}


def unshimmed_copy(path, dest):
    """A copy of the shimmed FMU at ``path`` with pythonfmu's binaries back in place (for comparisons)."""
    path, dest = Path(path), Path(dest)
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as dst:
        _, ident = _read_description(src)
        for info in src.infolist():
            name = info.filename
            if name == GUID_FILE or any(name == f"binaries/{p}/{ident}{s}" for p, (_, s) in PLATFORMS.items()):
                continue
            for p, (_, s) in PLATFORMS.items():
                if name == f"binaries/{p}/{ident}{REAL_SUFFIX}{s}":
                    name = f"binaries/{p}/{ident}{s}"
            info2 = zipfile.ZipInfo(name, info.date_time)
            info2.compress_type, info2.external_attr = info.compress_type, info.external_attr
            dst.writestr(info2, src.read(info.filename))
    return dest

