"""The docs run as a newcomer pastes them: every ``python`` block of README.md and of each docs page,
in order, in one interpreter per file, from a folder laid out like the repository root with the
FMUs built; and the shell blocks marked ``<!-- test: run -->`` (cheap commands).

Every number the docs quote as measured names its source (issue 11), in an HTML comment in its
paragraph or table: ``<!-- source: tests/test_x.py::test_name -->`` (the test asserts it),
``<!-- source: benchmarks/bench_x.py -->`` (the script prints it) or ``<!-- source: output: NAME -->``
(the quoted output block NAME of the same page); several are separated by ``;``.  Checked here: every
cited test file and test function and every cited benchmark exists, and every cited output exists.

A quoted output is checked against the command itself: a shell block marked
``<!-- test: run, output: NAME -->`` runs, and the block marked ``<!-- output: NAME -->`` must be in
its standard output (paths under the folder it runs in shown relative to it): the quote is cut at
lines ``...`` into pieces, each piece must appear there as consecutive lines (trailing spaces aside),
the pieces in order.  Leave timings out of such a quote
(replace them by ``...``): they cannot be compared.

A timing is quoted with the load average it was measured at, so a paragraph (or table) that says
"load average" must cite its source (a benchmark, or a quoted output).
"""

import os
import re
import subprocess
import sys

import pytest

from conftest import REPO

PAGES = ["README.md"] + sorted(os.path.join("docs", f) for f in os.listdir(os.path.join(REPO, "docs"))
                               if f.endswith(".md"))
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
RUN = re.compile(r"<!-- test: run(?:, output: ([\w-]+))? -->\s*$")
OUTPUT = re.compile(r"<!-- output: ([\w-]+) -->\s*$")
SOURCE = re.compile(r"<!-- source: (.*?) -->")


def read(page):
    return open(os.path.join(REPO, page), encoding="utf-8").read()


def blocks(page, lang, with_output=False):
    """The page's ``lang`` blocks (bash: only the marked ones), in order; with ``with_output``,
    (block, name of the output it must print or None) pairs."""
    text = read(page)
    out = []
    for mt in FENCE.finditer(text):
        if mt.group(1) != lang:
            continue
        name = None
        if lang == "bash":
            mark = RUN.search(text[:mt.start()].rstrip().rsplit("\n", 1)[-1])
            if not mark:
                continue
            name = mark.group(1)
        out.append((mt.group(2), name) if with_output else mt.group(2))
    return out


def outputs(page):
    """name -> the text of the page's block marked ``<!-- output: name -->``."""
    text = read(page)
    found = {}
    for mt in FENCE.finditer(text):
        mark = OUTPUT.search(text[:mt.start()].rstrip().rsplit("\n", 1)[-1])
        if mark:
            assert mark.group(1) not in found, f"{page}: two outputs named {mark.group(1)}"
            found[mark.group(1)] = mt.group(2)
    return found


def quoted_in(quote, printed):
    """None if every piece of ``quote`` (cut at lines ``...``) is consecutive lines of ``printed``, the
    pieces in order; else the first piece that is not."""
    lines = [ln.rstrip() for ln in printed.splitlines()]
    pieces, piece = [], []
    for ln in quote.rstrip("\n").splitlines():
        if ln.strip() == "...":
            pieces.append(piece)
            piece = []
        else:
            piece.append(ln.rstrip())
    pieces.append(piece)
    at = 0
    for piece in (p for p in pieces if p):
        for i in range(at, len(lines) - len(piece) + 1):
            if lines[i:i + len(piece)] == piece:
                at = i + len(piece)
                break
        else:
            return "\n".join(piece)
    return None


def paragraphs(page):
    """The page's paragraphs and tables (text between blank lines, code blocks left out)."""
    return [p for p in re.split(r"\n\s*\n", FENCE.sub("", read(page))) if p.strip()]


@pytest.fixture(scope="module")
def root(built, tmp_path_factory):
    """A folder like the repository root: examples/, tests/, .venv, and build/ holding the built FMUs."""
    folder = tmp_path_factory.mktemp("docs_root")
    for name in ("examples", "tests", "benchmarks"):
        os.symlink(os.path.join(REPO, name), folder / name)
    fmus = os.path.dirname(built["example3"]["controller"]["path"])
    from hgadapt.build import build
    build(["example3"], fmus, runtime="native", validate=False)    # `hgadapt build example3 --out build`
    os.symlink(fmus, folder / "build")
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
    quotes = outputs(page)
    for block, name in blocks(page, "bash", with_output=True):
        out = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=root, capture_output=True, text=True,
                             env=_env(), timeout=600)
        assert out.returncode == 0, f"{page}: {block}\n{out.stderr[-3000:]}"
        if name is not None:
            assert name in quotes, f"{page}: no block marked <!-- output: {name} -->"
            printed = out.stdout
            for folder in {str(root), os.path.realpath(root)}:      # paths under the folder, as the docs show them
                printed = printed.replace(folder + os.sep, "")
            missing = quoted_in(quotes[name], printed)
            assert missing is None, (f"{page}: the output {name} quotes\n{missing}\nwhich the command did not "
                                     f"print; it printed\n{printed[:6000]}")


def test_every_quoted_output_has_its_command():
    for page in PAGES:
        made = {name for _, name in blocks(page, "bash", with_output=True) if name}
        for name in outputs(page):
            assert name in made, f"{page}: the output {name} has no <!-- test: run, output: {name} --> block"


def test_quote_check_cuts_at_ellipses():
    printed = "a\nb 1.0  \nc\nd\ne\n"
    assert quoted_in("b 1.0\nc\n...\ne\n", printed) is None
    assert quoted_in("a\nc\n", printed) == "a\nc"            # not consecutive
    assert quoted_in("d\n...\nb 1.0\n", printed) == "b 1.0"   # not in order
    assert quoted_in("b 1.1\n", printed) == "b 1.1"


def _check_source(page, ref):
    ref = ref.strip()
    if ref.startswith("output:"):
        name = ref.split(":", 1)[1].strip()
        assert name in outputs(page), f"{page} cites the output {name}, which the page does not quote"
        return
    path, _, func = ref.partition("::")
    full = os.path.join(REPO, path)
    assert os.path.isfile(full), f"{page} cites {path}, which does not exist"
    if path.startswith("tests/"):
        assert path.endswith(".py") and os.path.basename(path).startswith("test_") and func, \
            f"{page} cites {ref}: cite a test function, tests/test_x.py::test_name"
        assert re.search(rf"^def {re.escape(func)}\(", open(full, encoding="utf-8").read(), re.M), \
            f"{page} cites {ref}: {path} has no test {func}"
    else:
        assert path.startswith("benchmarks/") and path.endswith(".py") and not func, \
            f"{page} cites {ref}: a source is a test, a benchmark script or an output of the page"


def test_every_cited_source_exists():
    for page in PAGES:
        for refs in SOURCE.findall(read(page)):
            for ref in refs.split(";"):
                _check_source(page, ref)


def test_a_timing_cites_its_source():
    for page in PAGES:
        for para in paragraphs(page):
            if "load average" in para:
                assert SOURCE.search(para), f"{page}: a timing without its source:\n{para[:400]}"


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


# The README's Status names what is open.  Each open item carries, in a comment, the words that
# would say it works (``<!-- open: REGEX -->``, case-insensitive, any run of spaces or a line break
# between words): when they are found anywhere else (the other pages, the README outside its
# Status, the examples, the package's code and docstrings, the tests), the feature is documented as
# working and the Status is stale.  An open item without such a comment fails, and so does one whose
# words are not about the item (they must match its own text).  This holds the Status to what the
# rest says; it cannot see a feature documented in other words, which is why the words are chosen
# as the docs would write them (and may list several phrasings, REGEX alternatives).
OPEN = re.compile(r"<!-- open: (.*?) -->", re.S)


def status_section(readme):
    """The text of the README's ``## Status`` section."""
    start = readme.index("## Status")
    end = readme.find("\n## ", start + 1)
    return readme[start:] if end < 0 else readme[start:end]


def open_items(status):
    """[(item text, its REGEX or None)] for the bullets after the Status's ``Open`` paragraph."""
    after = status[status.index("\nOpen"):]
    items = re.findall(r"^- (.*?)(?=^- |\Z)", after, re.S | re.M)
    out = []
    for item in items:
        mark = OPEN.search(item)
        out.append((OPEN.sub("", item).strip(), mark.group(1).strip() if mark else None))
    return out


def _corpus(readme):
    """name -> text of every place a working feature would be written up (not this file)."""
    texts = {"README.md (outside Status)": readme.replace(status_section(readme), "")}
    texts.update((page, read(page)) for page in PAGES[1:])
    for folder in ("examples", "hgadapt", "tests", "fmu_src"):
        for dirpath, _, files in os.walk(os.path.join(REPO, folder)):
            for f in files:
                path = os.path.join(dirpath, f)
                if f.endswith((".py", ".md", ".c", ".h")) and path != os.path.abspath(__file__):
                    texts[os.path.relpath(path, REPO)] = open(path, encoding="utf-8").read()
    return texts


def _words(regex):
    return re.compile(r"\s+".join(regex.split(" ")), re.I)


def stale_open_items(readme, corpus):
    """What is wrong with the Status's open items: [(item, why)] (empty when it holds)."""
    wrong = []
    for item, regex in open_items(status_section(readme)):
        if regex is None:
            wrong.append((item, "no <!-- open: WORDS --> comment"))
            continue
        words = _words(regex)
        if not words.search(item):
            wrong.append((item, f"its words {regex!r} are not in the item itself"))
        wrong += [(item, f"documented as working in {name}") for name, text in corpus.items() if words.search(text)]
    return wrong


def test_the_status_names_no_open_feature_that_is_documented_as_working():
    readme = read("README.md")
    assert open_items(status_section(readme)), "the Status lists no open item (or lost its Open paragraph)"
    wrong = stale_open_items(readme, _corpus(readme))
    assert not wrong, f"README Status: {wrong}"


def test_the_status_check_catches_a_working_feature_named_as_open():
    # the Status before issue 17 named expression references as open, which docs/design.md and
    # examples/two_tone.py show working
    readme = read("README.md")
    old = readme.replace(status_section(readme), "## Status\n\nDone: the core library.\n\nOpen:\n\n"
                         "- user references given as expressions in t (both runtimes). <!-- open: expressions? in t -->\n"
                         "- the reference folded into the controller FMU.\n")
    wrong = stale_open_items(old, _corpus(old))
    where = {why for item, why in wrong if item.startswith("user references")}
    assert {"documented as working in docs/design.md", "documented as working in examples/two_tone.py"} <= where
    assert ("the reference folded into the controller FMU.", "no <!-- open: WORDS --> comment") in wrong
    off = readme.replace("<!-- open: (reference|y_r)", "<!-- open: (sweep|y_r)")
    assert any("not in the item itself" in why for _, why in stale_open_items(off, {}))
