"""JUnit XML for ``blfrun check --junit``: one test suite per scenario (or run folder), one test case per check.

A required check whose status is not the expected one is a ``<failure>``; a check that is not applicable and not
required, or not required at all, is ``<skipped>``; an input that could not be read is an ``<error>``. Every test
case carries the check's value, limit, worst case and explanation in ``<system-out>``, so CI systems (GitLab,
Jenkins, GitHub test reporters) show why. The format is the common subset those tools read (the Ant/Surefire
schema: ``testsuites`` > ``testsuite`` > ``testcase``). Every text is made XML-safe (:func:`_xml_safe`): a control
character in a scenario name must not make the file unreadable to the CI that asked for it.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from blfrun.checks.formatting import format_limit, format_value
from blfrun.io import atomic_write_bytes

__all__ = ["SuiteResult", "junit_xml", "write_junit"]


@dataclass
class SuiteResult:
    """The checks of one scenario or run folder, as :func:`junit_xml` reads them.

    Attributes
    ----------
    name : str
        Scenario name.
    source : str
        The scenario file or run folder given on the command line.
    checks : list of dict
        :meth:`blfrun.checks.Check.to_dict` entries with ``expected``, ``required`` and ``as_expected`` filled in.
    status : str
        Run status.
    seconds : float
        Time spent simulating and checking.
    error : str, optional
        Why the input could not be checked (then ``checks`` is empty).
    """

    name: str
    source: str
    checks: list[dict] = field(default_factory=list)
    status: str = ""
    seconds: float = 0.0
    error: str | None = None


def _text(c: dict) -> str:
    lines = [
        f"{c['name']}: {c.get('title', '')}",
        f"status {c['status']} (expected {c.get('expected')}), value {format_value(c)}, limit {format_limit(c)}",
    ]
    for key in ("where", "reason", "detail"):
        if c.get(key):
            lines.append(f"{key}: {c[key]}")
    return "\n".join(lines)


# what XML 1.0 cannot hold, even as a character reference (control characters but tab, newline and return; lone
# surrogates, as a file name read with surrogateescape gives; U+FFFE, U+FFFF)
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def _xml_safe(text: str) -> str:
    """``text`` with each character XML cannot hold written as its Python escape (``\\u0001``): still readable,
    still telling two names apart, and the document well-formed."""
    return _NOT_XML.sub(lambda m: f"\\u{ord(m.group()):04x}", text)


def _make_xml_safe(root: ET.Element) -> None:
    """Apply :func:`_xml_safe` to every text and attribute value of the tree (names, messages, check details: all
    of them can come from a scenario or a plugin)."""
    for el in root.iter():
        if el.text:
            el.text = _xml_safe(el.text)
        for k, v in list(el.attrib.items()):
            el.set(k, _xml_safe(v))


def junit_xml(suites: list[SuiteResult]) -> bytes:
    """The JUnit XML document for a list of suites (UTF-8 bytes with an XML declaration)."""
    root = ET.Element("testsuites", name="blfrun check")
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    for s in suites:
        suite = ET.SubElement(root, "testsuite", name=s.name, timestamp=stamp, hostname="blfrun")
        counts = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
        props = ET.SubElement(suite, "properties")
        ET.SubElement(props, "property", name="source", value=s.source)
        ET.SubElement(props, "property", name="run_status", value=s.status)
        classname = f"blfrun.{s.name}"
        if s.error is not None:
            case = ET.SubElement(suite, "testcase", classname=classname, name="input", time="0")
            ET.SubElement(case, "error", message=s.error, type="invalid-input").text = s.error
            counts["tests"] += 1
            counts["errors"] += 1
        per_case = s.seconds / max(1, len(s.checks))
        for c in s.checks:
            case = ET.SubElement(suite, "testcase", classname=classname, name=c["name"], time=f"{per_case:.3f}")
            counts["tests"] += 1
            required = c.get("required", True)
            if not required:
                ET.SubElement(case, "skipped", message=f"not required (status {c['status']})")
                counts["skipped"] += 1
            elif not c.get("as_expected"):
                msg = f"{c['status']}, expected {c.get('expected')}" + (f": {c['reason']}" if c.get("reason") else "")
                ET.SubElement(case, "failure", message=msg, type="not-as-expected").text = _text(c)
                counts["failures"] += 1
            ET.SubElement(case, "system-out").text = _text(c)
        for k, v in counts.items():
            suite.set(k, str(v))
            totals[k] += v
        suite.set("time", f"{s.seconds:.3f}")
    for k, v in totals.items():
        root.set(k, str(v))
    root.set("time", f"{sum(s.seconds for s in suites):.3f}")
    _make_xml_safe(root)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def write_junit(path: Path, suites: list[SuiteResult]) -> Path:
    """Write :func:`junit_xml` atomically to ``path`` (missing parent folders are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, junit_xml(suites))
    return path
