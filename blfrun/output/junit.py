"""JUnit XML for ``blfrun check --junit``: one test suite per scenario (or run folder), one test case per check.

A required check whose status is not the expected one is a ``<failure>``; a check that is not applicable and not
required, or not required at all, is ``<skipped>``; an input that could not be read is an ``<error>``. Every test
case carries the check's value, limit, worst case and explanation in ``<system-out>``, so CI systems (GitLab,
Jenkins, GitHub test reporters) show why. The format is the common subset those tools read (the Ant/Surefire
schema: ``testsuites`` > ``testsuite`` > ``testcase``).

Every text and attribute is well-formed XML 1.0 whatever it holds (a run folder's name, an error message, a
plugin's texts): the characters XML 1.0 does not allow (C0 controls but tab and newlines, lone surrogates,
U+FFFE, U+FFFF) are written as ``\\xNN`` / ``\\uNNNN`` escapes (:func:`xml_safe`).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from blfrun.analysis.checks.formatting import format_limit, format_value
from blfrun.core.files import atomic_write_bytes
from blfrun.core.plugins import PluginError

__all__ = ["SuiteResult", "junit_xml", "write_junit", "xml_safe"]

# what XML 1.0 does not allow (its Char production): controls but tab and newlines, surrogates, U+FFFE and U+FFFF
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def xml_safe(text: str) -> str:
    """``text`` with every character XML 1.0 cannot hold written as a ``\\xNN`` (``\\uNNNN``) escape."""
    return _NOT_XML.sub(lambda m: f"\\x{ord(m[0]):02x}" if ord(m[0]) < 0x100 else f"\\u{ord(m[0]):04x}", text)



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
        :meth:`blfrun.analysis.checks.Check.to_dict` entries with ``expected``, ``required`` and ``as_expected`` filled
        in.
    status : str
        Run status.
    seconds : float
        Time spent on the input: reading, validating and building it, simulating (compiling included) and checking.
    error : str, optional
        Why the input could not be checked (then ``checks`` is empty).
    error_type : str
        The JUnit type of that error: ``invalid-input``, or ``plugin-error`` (a plugin failed on the input).
    """

    name: str
    source: str
    checks: list[dict] = field(default_factory=list)
    status: str = ""
    seconds: float = 0.0
    error: str | None = None
    error_type: str = "invalid-input"

    @classmethod
    def of_error(cls, name: str, source: str, error: Exception) -> SuiteResult:
        """The suite of an input that could not be checked because of ``error``."""
        kind = "plugin-error" if isinstance(error, PluginError) else "invalid-input"
        return cls(name, source, error=str(error), error_type=kind)


def _text(c: dict) -> str:
    lines = [
        f"{c['name']}: {c.get('title', '')}",
        f"status {c['status']} (expected {c.get('expected')}), value {format_value(c)}, limit {format_limit(c)}",
    ]
    for key in ("where", "reason", "detail"):
        if c.get(key):
            lines.append(f"{key}: {c[key]}")
    return "\n".join(lines)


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
            ET.SubElement(case, "error", message=s.error, type=s.error_type).text = s.error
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
    for el in root.iter():  # one place for every text written, whatever a name, a message or a plugin holds
        el.text = None if el.text is None else xml_safe(str(el.text))
        for k, v in el.attrib.items():
            el.set(k, xml_safe(str(v)))
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def write_junit(path: Path, suites: list[SuiteResult]) -> Path:
    """Write :func:`junit_xml` atomically to ``path`` (missing parent folders are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, junit_xml(suites))
    return path
