"""A C compiler for the native FMUs: the machine's ``cc``, or the ``ziglang`` package.

``ziglang`` (PyPI, in the ``native`` extra) is a clang-based C compiler installed by
pip alone; with it one machine also cross-compiles the Windows and macOS binaries
(``--platforms linux64,win64,darwin64``).  The generic C is compiled with warnings
as errors and without floating-point contraction (``-ffp-contract=off``), so that
the native FMU computes what the Python controller computes, operation by operation.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

from ..errors import HgadaptError

__all__ = ["Compiler", "find_compiler", "PLATFORMS", "FLAGS", "WARNINGS", "have_compiler"]

# FMI 2.0 platform folder -> (zig target, shared-library suffix)
PLATFORMS = {"linux64": ("x86_64-linux-gnu.2.17", ".so"), "win64": ("x86_64-windows-gnu", ".dll"),
             "darwin64": ("x86_64-macos", ".dylib")}
WARNINGS = ["-Wall", "-Wextra", "-Werror", "-Wpedantic", "-Wshadow", "-Wstrict-prototypes"]
FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fvisibility=hidden"] + WARNINGS

_NO_COMPILER = ("no C compiler found for the native FMUs: install the ziglang package with "
                "pip install \"hgadapt[native]\" (a C compiler installed by pip alone), or a system cc; "
                "or build the Python FMUs with --runtime python")


@dataclass(frozen=True)
class Compiler:
    """A C compiler command (``argv``) and whether it is zig (which can cross-compile)."""

    argv: tuple
    zig: bool

    @property
    def name(self):
        return "zig cc (ziglang)" if self.zig else self.argv[0]

    def platforms(self):
        """The FMI platforms this compiler can build for."""
        return tuple(PLATFORMS) if self.zig else ("linux64",)

    def compile(self, sources, include_dirs, output, platform="linux64", extra=()):
        """Compile C ``sources`` into the shared library ``output``.

        Raises
        ------
        HgadaptError
            With the compiler's own message when it fails.
        """
        if platform not in self.platforms():
            raise HgadaptError(f"{self.name} cannot build for {platform}: cross-compiling needs zig "
                               "(pip install \"hgadapt[native]\")")
        cmd = list(self.argv)
        if self.zig:
            cmd += ["-target", PLATFORMS[platform][0]]
        cmd += FLAGS + ["-shared"] + (["-fPIC"] if platform != "win64" else [])
        cmd += [f"-I{d}" for d in include_dirs] + [str(s) for s in sources] + list(extra)
        cmd += ["-o", str(output)]
        if platform != "win64":
            cmd += ["-lm"]
        env = dict(os.environ)
        if self.zig:
            # zig keeps a cache; a fresh machine may have no writable home.  One cache per zig
            # installation: two (say, two virtual environments) sharing one keep rebuilding the
            # Windows C runtime in it, minutes per compile (measured), each for the other.
            # The installation is the ziglang package's folder: cmd[0] is the Python interpreter,
            # whose real path is the same in every virtual environment made from it.
            spec = importlib.util.find_spec("ziglang")
            home = os.path.dirname(spec.origin) if spec is not None and spec.origin else cmd[0]
            own = hashlib.sha256(os.path.realpath(home).encode()).hexdigest()[:12]
            env.setdefault("ZIG_GLOBAL_CACHE_DIR", os.path.join(_cache_root(), "zig", own))
            env.setdefault("ZIG_LOCAL_CACHE_DIR", os.path.join(_cache_root(), "zig-local", own))
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        except OSError as exc:
            raise HgadaptError(f"could not run the C compiler {cmd[0]}: {exc}") from None
        if res.returncode != 0:
            raise HgadaptError(f"the C compiler ({self.name}) failed for {platform}:\n"
                               f"{(res.stderr or res.stdout).strip()}")
        return output


def _cache_root():
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hgadapt")


def _zig():
    if importlib.util.find_spec("ziglang") is None:
        return None
    return Compiler((sys.executable, "-m", "ziglang", "cc"), True)


def find_compiler(need_cross=False):
    """The compiler to use: ``$HGADAPT_CC``, else the machine's cc/gcc/clang, else zig.

    With ``need_cross`` (Windows or macOS binaries wanted) zig is required.
    ``HGADAPT_CC=zig`` selects zig even when a system compiler exists.

    Raises
    ------
    HgadaptError
        When there is none, naming the fix (``pip install "hgadapt[native]"``).
    """
    choice = os.environ.get("HGADAPT_CC", "").strip()
    if need_cross or choice == "zig":
        z = _zig()
        if z is None:
            raise HgadaptError("Windows and macOS binaries need the zig C compiler: pip install \"hgadapt[native]\""
                               if need_cross else _NO_COMPILER)
        return z
    if choice:
        path = shutil.which(choice)
        if path is None:
            raise HgadaptError(f"HGADAPT_CC = {choice!r} is not a command on PATH")
        return Compiler((path,), False)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return Compiler((path,), False)
    z = _zig()
    if z is None:
        raise HgadaptError(_NO_COMPILER)
    return z


def have_compiler():
    """True when :func:`find_compiler` would find one."""
    try:
        find_compiler()
    except HgadaptError:
        return False
    return True
