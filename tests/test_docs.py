"""The docs run as a newcomer pastes them: every ``python`` block of README.md and of each docs page,
in order, in one interpreter per file, from a folder laid out like the repository root with the
FMUs built; and the shell blocks marked ``<!-- test: run -->`` (cheap commands)."""

import os
import re
import subprocess
import sys

import pytest

from conftest import REPO

PAGES = ["README.md"] + sorted(os.path.join("docs", f) for f in os.listdir(os.path.join(REPO, "docs"))
                               if f.endswith(".md"))
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def blocks(page, lang):
    text = open(os.path.join(REPO, page), encoding="utf-8").read()
    out = []
    for mt in FENCE.finditer(text):
        if mt.group(1) != lang:
            continue
        if lang == "bash" and not text[:mt.start()].rstrip().endswith("<!-- test: run -->"):
            continue
        out.append(mt.group(2))
    return out


@pytest.fixture(scope="module")
def root(built, tmp_path_factory):
    """A folder like the repository root: examples/, tests/, .venv, and build/ holding the built FMUs."""
    folder = tmp_path_factory.mktemp("docs_root")
    for name in ("examples", "tests", "benchmarks"):
        os.symlink(os.path.join(REPO, name), folder / name)
    os.symlink(os.path.dirname(built["example3"]["controller"]["path"]), folder / "build")
    os.symlink(os.path.dirname(os.path.dirname(sys.executable)), folder / ".venv")
    return folder


def _env():
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=REPO)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    return env


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p, "python")])
def test_python_blocks_run_in_order(page, root):
    code = "\n\n".join(blocks(page, "python"))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, env=_env(),
                         timeout=600)
    assert out.returncode == 0, f"{page}:\n{out.stderr[-3000:]}"


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p, "bash")])
def test_marked_shell_blocks_run(page, root):
    for block in blocks(page, "bash"):
        out = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=root, capture_output=True, text=True,
                             env=_env(), timeout=600)
        assert out.returncode == 0, f"{page}: {block}\n{out.stderr[-3000:]}"


def test_every_page_is_linked_from_the_readme_and_every_link_resolves():
    readme = open(os.path.join(REPO, "README.md"), encoding="utf-8").read()
    for page in PAGES[1:]:
        assert f"({page})" in readme or f"({os.path.basename(page)})" in _linked_text(), page
    for page in PAGES:
        text = open(os.path.join(REPO, page), encoding="utf-8").read()
        base = os.path.dirname(os.path.join(REPO, page))
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text):
            assert os.path.exists(os.path.join(base, target)), f"{page} links {target}, which does not exist"


def _linked_text():
    return "".join(open(os.path.join(REPO, p), encoding="utf-8").read() for p in PAGES)


def test_readme_is_short():
    assert os.path.getsize(os.path.join(REPO, "README.md")) <= 12 * 1024
