"""A C compiler for the native FMUs: the machine's ``cc``, or the ``ziglang`` package.

``ziglang`` (PyPI, in the ``native`` extra) is a clang-based C compiler installed by
pip alone; with it one machine also cross-compiles the Windows and macOS binaries
(``--platforms linux64,win64,darwin64``).  The generic C is compiled with warnings
as errors and without floating-point contraction (``-ffp-contract=off``), so that
the native FMU computes what the Python controller computes, operation by operation.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import HgadaptError

__all__ = ["Compiler", "find_compiler", "PLATFORMS", "FLAGS", "WARNINGS", "have_compiler", "cache_root",
           "zig_environment", "zig_version", "compiler_identity", "content_key", "compile_once"]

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
        if platform != "win64":
            extra_libs = ["-lm"]
        else:
            extra_libs = []
        cache_key = None
        if os.environ.get("HGADAPT_COMPILE_CACHE", "1").strip() != "0":
            cache_key = self._cache_key(cmd + extra_libs, sources, include_dirs, platform)
            hit = _compile_cache_path(cache_key, output)
            if hit.is_file():
                shutil.copyfile(hit, output)
                return output
        cmd += ["-o", str(output)] + extra_libs
        env = dict(os.environ)
        if self.zig:
            for key, value in zig_environment().items():
                env.setdefault(key, value)
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        except OSError as exc:
            raise HgadaptError(f"could not run the C compiler {cmd[0]}: {exc}") from None
        if res.returncode != 0:
            raise HgadaptError(f"the C compiler ({self.name}) failed for {platform}:\n"
                               f"{(res.stderr or res.stdout).strip()}")
        if cache_key is not None:
            _store(output, _compile_cache_path(cache_key, output))
        return output

    def identity(self):
        """What names this compiler's output: :func:`compiler_identity`."""
        return compiler_identity(tuple(self.argv), self.zig)

    def _cache_key(self, cmd, sources, include_dirs, platform):
        flags = cmd[len(self.argv):]          # the compiler itself is named by its identity
        parts = [self.identity(), platform] + [c for c in flags if not c.startswith("-I")
                                               and c not in {str(s) for s in sources}]
        # the headers a source may include, by content
        headers = [h for folder in include_dirs for h in sorted(Path(folder).glob("*.h"))]
        return content_key(parts, list(sources) + headers)


def content_key(parts, files):
    """A cache key: the SHA-256 (hex) of the strings ``parts`` and of each file's name and content, in order."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(str(part).encode() + b"\0")
    for f in files:
        f = Path(f)
        digest.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return digest.hexdigest()


def compile_once(compiler, sources, include_dirs, path, platform="linux64", extra=(), check=None):
    """The library at ``path`` (a cache entry named by its key), compiled there when it is missing.

    It is compiled in a temporary folder beside ``path`` and renamed into place: whole or not at
    all, whoever else compiles it meanwhile.  ``check(built)``, when given, may raise before the
    library takes its place.
    """
    path = Path(path)
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    stem = path.name.split("-", 1)[0]
    with tempfile.TemporaryDirectory(prefix=".compiling-", dir=path.parent) as tmp:
        out = Path(tmp) / (stem + path.suffix)
        compiler.compile(sources, include_dirs, out, platform=platform, extra=list(extra))
        if check is not None:
            check(out)
        os.replace(out, path)
    return path


@functools.lru_cache(maxsize=None)
def compiler_identity(argv, zig):
    """What makes a compiler's output what it is: zig's version, or the cc binary and its --version
    (a part of every cache key: the compile cache, the status shims', the C loop's)."""
    if zig:
        return f"zig {zig_version()}"
    path = os.path.realpath(shutil.which(argv[0]) or argv[0])
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    return f"{path} {out.strip()}"


def _compile_cache_path(key, output):
    """Where the library compiled under ``key`` is kept: ``<cache>/native/<key><suffix>``."""
    return Path(cache_root()) / "native" / (key + Path(output).suffix)


def _store(built, dest):
    """Put a copy of ``built`` at ``dest`` whole or not at all (a temporary file, then renamed)."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=".part-")
        os.close(fd)
        shutil.copyfile(built, tmp)
        os.replace(tmp, dest)
    except OSError:                 # a cache that cannot be written only costs the next compile
        pass


def cache_root():
    """hgadapt's cache folder: ``$HGADAPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/hgadapt``, else ``~/.cache/hgadapt``.

    It holds zig's cache, the compiled status shims (:mod:`hgadapt.native.pyshim`) and
    the native FMUs' compiled libraries (``native/``: one per compiler, platform, flags and
    source and header content, so a rebuild of unchanged C copies the library; set
    ``HGADAPT_COMPILE_CACHE=0`` to compile every time);
    everything in it can be deleted at any time.  When it cannot be created (a read-only
    home), a folder of this user under the temporary directory stands in.
    """
    root = os.environ.get("HGADAPT_CACHE_DIR", "").strip()
    if not root:
        base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "hgadapt")
    try:
        os.makedirs(root, exist_ok=True)
        if os.access(root, os.W_OK):
            return root
    except OSError:
        pass
    uid = os.getuid() if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    root = os.path.join(tempfile.gettempdir(), f"hgadapt-cache-{uid}")
    os.makedirs(root, exist_ok=True)
    return root


def zig_version():
    """The version of the ``ziglang`` package this Python imports (None without it)."""
    try:
        return importlib.metadata.version("ziglang")
    except importlib.metadata.PackageNotFoundError:
        return None


def _zig_lib():
    spec = importlib.util.find_spec("ziglang")
    if spec is None or not spec.submodule_search_locations:
        return None
    lib = os.path.join(list(spec.submodule_search_locations)[0], "lib")
    return lib if os.path.isdir(lib) else None


def _link_or_copy(src, dst):
    try:
        os.link(src, dst)
    except OSError:                    # another file system, or no hard links: a copy
        shutil.copy2(src, dst)


def _shared_lib(folder, own):
    """``folder/lib``: one copy (hard links where it can) of the zig library, made once, atomically."""
    dest = os.path.join(folder, "lib")
    if os.path.isdir(dest):
        return dest
    part = tempfile.mkdtemp(prefix=".lib-", dir=folder)
    try:
        shutil.copytree(own, os.path.join(part, "lib"), copy_function=_link_or_copy, symlinks=True)
        try:
            os.rename(os.path.join(part, "lib"), dest)
        except OSError:
            if not os.path.isdir(dest):    # not another build that got there first
                raise
    finally:
        shutil.rmtree(part, ignore_errors=True)
    return dest


def zig_environment():
    """The environment zig compiles in: one cache per zig version, shared by every installation.

    zig keys its cache entries (the Windows C runtime above all: about two minutes of CPU
    to build, measured) by the path of its library folder, not by its version.  Two
    installations of one version (two virtual environments) sharing a cache folder
    therefore each build their own runtime in it, side by side.  Here every installation
    of version V compiles with one library path, ``<cache>/zig-V/lib`` (hard links to
    the first installation's files, so it outlives that environment), and one cache,
    ``<cache>/zig-V/cache``: the runtime is built once per version and machine.  A
    variable the caller set (``ZIG_GLOBAL_CACHE_DIR``, ``ZIG_LIB_DIR``) is kept.
    """
    version, own = zig_version(), _zig_lib()
    folder = os.path.join(cache_root(), f"zig-{version or 'unknown'}")
    env = {"ZIG_GLOBAL_CACHE_DIR": os.path.join(folder, "cache"),
           "ZIG_LOCAL_CACHE_DIR": os.path.join(folder, "local")}
    if version and own and "ZIG_LIB_DIR" not in os.environ:
        try:
            os.makedirs(folder, exist_ok=True)
            env["ZIG_LIB_DIR"] = _shared_lib(folder, own)
        except OSError:
            pass      # this installation's own library folder: its entries sit beside the others'
    return env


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
