"""The reports of ``hgadapt check``: JUnit XML for CI servers, a Markdown table, and JSON.

- :func:`junit_xml`: one ``<testcase>`` per check (``classname`` ``hgadapt.check.<kind>``);
  a failing check carries ``<failure message="...">`` whose message holds, for the first
  requirement that does not hold, the measured value and the bound (the element's text lists
  every one, then what was required); a check that could not run as written carries
  ``<error>``.  The check's folder is a ``folder`` property and an attachment
  (``[[ATTACHMENT|path]]`` in ``<system-out>``, the convention of Jenkins' and GitLab's
  JUnit readers).  GitHub Actions, GitLab and Jenkins show these as test results.
- :func:`markdown`: a table, one row per check (result, measured, required, folder), as
  GitHub Actions shows it from ``$GITHUB_STEP_SUMMARY``.
- :func:`write_reports`: ``report.json`` (every result, :meth:`CheckResult.to_dict`),
  ``summary.md`` and, when asked, the JUnit file; the table also appended to the file named
  by ``$GITHUB_STEP_SUMMARY`` when that variable is set.
"""

from __future__ import annotations

import datetime
import os
import socket
import xml.etree.ElementTree as ET

from .._files import write_json, write_text

__all__ = ["junit_xml", "markdown", "write_reports"]


def _message(res):
    if res.failures:
        return res.failures[0].text
    return res.reason or ""


def junit_xml(results, suite="hgadapt check"):
    """The JUnit XML text of ``results`` (a list of :class:`~hgadapt.cosim.checks.CheckResult`)."""
    failures = sum(1 for r in results if r.status == "failed")
    errors = sum(1 for r in results if r.status == "error")
    total = sum(r.wall_s for r in results)
    stamp = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    root = ET.Element("testsuites", name=suite, tests=str(len(results)), failures=str(failures),
                      errors=str(errors), time=f"{total:.3f}")
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(results)), failures=str(failures),
                       errors=str(errors), skipped="0", time=f"{total:.3f}", timestamp=stamp,
                       hostname=socket.gethostname())
    for r in results:
        tc = ET.SubElement(ts, "testcase", classname=f"hgadapt.check.{r.kind}", name=r.name, time=f"{r.wall_s:.3f}")
        props = ET.SubElement(tc, "properties")
        if r.folder:
            ET.SubElement(props, "property", name="folder", value=r.folder)
        for i, req in enumerate(r.requirements):
            ET.SubElement(props, "property", name=f"requirement_{i + 1}", value=req)
        if r.status != "passed":
            tag = "error" if r.status == "error" else "failure"
            el = ET.SubElement(tc, tag, message=_message(r),
                               type="bad input" if r.status == "error" else
                               ("requirement" if r.failures else "run failed"))
            body = [ln for ln in r.lines()]
            if r.requirements:
                body.append("required: " + "; ".join(r.requirements))
            el.text = "\n".join(body)
        out = []
        if r.folder:
            out.append(f"[[ATTACHMENT|{r.folder}]]")
        if r.measured:
            out.append("measured: " + "; ".join(f"{k} = {_value(v)}" for k, v in r.measured.items()))
        if out:
            ET.SubElement(tc, "system-out").text = "\n".join(out)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _value(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown(results, title="hgadapt check"):
    """A Markdown table of ``results``: check, kind, result, measured, required, folder."""
    n_bad = sum(1 for r in results if r.status != "passed")
    head = f"### {title}: {len(results) - n_bad} of {len(results)} checks passed\n\n"
    rows = ["| check | kind | result | measured | required | folder |", "|---|---|---|---|---|---|"]
    word = {"passed": "passed", "failed": "**FAILED**", "error": "**ERROR** (bad input)"}
    for r in results:
        if r.failures:
            measured = "; ".join(f.text for f in r.failures)
        elif r.reason:
            measured = r.reason
        else:
            measured = "; ".join(f"{k} = {_value(v)}" for k, v in r.measured.items() if k != "fmu")
        rows.append("| " + " | ".join(_cell(x) for x in (r.name, r.kind, word[r.status], measured,
                                                           "; ".join(r.requirements), f"`{r.folder}`")) + " |")
    return head + "\n".join(rows) + "\n"


def write_reports(results, out, junit=None, title="hgadapt check"):
    """``report.json`` and ``summary.md`` into ``out``, the JUnit XML to ``junit`` (a path) when given, and the
    table appended to ``$GITHUB_STEP_SUMMARY`` when that variable names a file.  Returns the paths written."""
    written = []
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "report.json")
    write_json(path, {"checks": [r.to_dict() for r in results],
                      "counts": {"checks": len(results), "passed": sum(r.status == "passed" for r in results),
                                 "failed": sum(r.status == "failed" for r in results),
                                 "error": sum(r.status == "error" for r in results)}})
    written.append(path)
    table = markdown(results, title)
    path = os.path.join(out, "summary.md")
    write_text(path, table)
    written.append(path)
    if junit:
        folder = os.path.dirname(os.path.abspath(junit))
        os.makedirs(folder, exist_ok=True)
        write_text(junit, junit_xml(results, title))
        written.append(junit)
    summary = os.environ.get("GITHUB_STEP_SUMMARY")
    if summary:
        with open(summary, "a", encoding="utf-8") as fh:       # appended: other steps write there too
            fh.write(table + "\n")
        written.append(summary)
    return written
