"""The C stepping loop of the co-simulation master: ``hgadapt/native/c/hg_loop.c``, compiled once per machine.

:func:`loop_library` compiles the C file with the compiler :func:`hgadapt.native.compiler.find_compiler`
finds (``cc`` or zig; warnings as errors, no floating-point contraction: :data:`~hgadapt.native.compiler.FLAGS`)
against fmpy's FMI 2.0 and 3.0 headers, for the machine it runs on, and keeps the shared library in
``<cache>/loop/`` (:func:`hgadapt.native.compiler.cache_root`) under a name that hashes the
source, the headers, the compiler and the flags.  An entry is written whole under a temporary
name and renamed into place, so processes compiling side by side (the workers of a sweep) never
read half a library.  :mod:`hgadapt.cosim.master` loads it with ctypes and falls back to its
Python loop when there is no compiler (or the compiler fails), with a one-line note.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import HgadaptError
from .compiler import FLAGS, find_compiler

__all__ = ["loop_library", "LOOP_SOURCE"]

LOOP_SOURCE = Path(__file__).parent / "c" / "hg_loop.c"


def _host_platform():
    if sys.platform.startswith("linux"):
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    return "win64", ".dll"


def loop_library(compiler=None, extra=(), folder=None):
    """The path of the compiled C loop for this machine (compiled and cached when missing).

    Parameters
    ----------
    compiler : hgadapt.native.compiler.Compiler, optional
        Default :func:`~hgadapt.native.compiler.find_compiler`.
    extra : sequence of str
        Further compiler flags (the tests' sanitizer build); part of the cache key.
    folder : str, optional
        Where to keep it (default ``<cache>/loop``).

    Raises
    ------
    HgadaptError
        No compiler, no FMI headers (fmpy), or the compiler's own message when it fails.
    """
    from .build import fmi_headers_dir
    from .compiler import cache_root, compile_once, compiler_identity, content_key
    compiler = compiler or find_compiler()
    headers = fmi_headers_dir()
    platform, suffix = _host_platform()
    if platform not in compiler.platforms():
        raise HgadaptError(f"{compiler.name} does not build for this machine ({platform})")
    key = content_key((platform, compiler_identity(compiler.argv, compiler.zig), " ".join(FLAGS), " ".join(extra)),
                      [LOOP_SOURCE, LOOP_SOURCE.parent / "hg_fmi3_headers.h"]
                      + sorted(Path(headers).glob("fmi[23]*.h")))
    folder = Path(folder) if folder else Path(cache_root()) / "loop"
    return compile_once(compiler, [LOOP_SOURCE], [headers], folder / f"hg_loop-{key[:20]}{suffix}",
                        platform=platform, extra=extra)
