"""JUnit XML (blfrun/output/junit.py): well-formed XML 1.0 whatever the names, messages and plugin texts hold."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from blfrun.output.junit import SuiteResult, junit_xml, write_junit, xml_safe

# what an attacker (a run folder's summary.json, a plugin's Finding, an error message) can put into a text
HOSTILE = ["nul\x00", "esc\x1b[31m", "bell\x07", "lone \ud800 surrogate", "low \udfff", "]]>", "<!--", "&amp;",
           "\ufffe\uffff", "\x7f\x85\u2028", "tab\tnew\nline\r"]  # fmt: skip


def _suites(text: str) -> list[SuiteResult]:
    check = {"name": f"c{text}", "title": text, "status": f"failed{text}", "expected": "passed", "required": True,
             "as_expected": False, "value": text, "limit": 1.0, "unit": text, "where": text, "reason": text,
             "detail": text}  # fmt: skip
    return [SuiteResult(f"s{text}", f"/tmp/{text}.toml", [check], text, 0.5),
            SuiteResult(f"e{text}", text, error=f"error: {text}", error_type="plugin-error")]  # fmt: skip


def _read(text: str) -> str:
    """A text as an XML parser reads it back from element content (line ends normalised to newlines)."""
    return text.replace("\r\n", "\n").replace("\r", "\n")


@pytest.mark.parametrize("text", HOSTILE, ids=lambda t: repr(t)[1:-1][:12])
def test_every_text_is_well_formed_xml_whatever_it_holds(tmp_path, text):
    """A name with U+0001 made a file that was not XML (exit 0); a lone surrogate could not be encoded at all."""
    path = write_junit(tmp_path / "j.xml", _suites(text))
    root = ET.parse(path).getroot()  # well-formed, or ParseError
    suites = root.findall("testsuite")
    assert [s.get("name") for s in suites] == [xml_safe(f"s{text}"), xml_safe(f"e{text}")]
    failure = suites[0].find("testcase/failure")
    assert _read(xml_safe(text)) in failure.text and xml_safe(text) in failure.get("message")
    (error,) = suites[1].iter("error")
    assert error.get("type") == "plugin-error" and error.text == _read(xml_safe(f"error: {text}"))
    assert root.get("tests") == "2" and root.get("failures") == "1" and root.get("errors") == "1"


def test_xml_safe_escapes_only_what_xml_cannot_hold():
    assert xml_safe("a\x00b\x1bc\ud800d\ufffe") == "a\\x00b\\x1bc\\ud800d\\ufffe"
    kept = "tab\tnew\nline\r é ∑ 😀 \x7f\x85 ]]> <&>"
    assert xml_safe(kept) == kept
    ET.fromstring(junit_xml([SuiteResult(kept, kept, error=kept)]))
