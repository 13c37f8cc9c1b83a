"""The outcome of a conformance run and its three renderings.

One `CheckResult` per stable check name; a `Report` holds them with a description of the device.
People read the table (`Report.table`), scripts the JSON (`Report.to_dict`), CI systems the JUnit
XML (`Report.junit_xml`, one `testcase` per check, a `failure` element for each failed one).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field

_CELL = 48  # widest measured/expected cell in the table; the JSON keeps the full text


@dataclass(frozen=True, slots=True)
class CheckResult:
    """One check: did it pass, what was measured, what the reference expects, and why not."""

    name: str
    passed: bool
    measured: str
    expected: str
    detail: str = ""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(slots=True)
class Report:
    """Every check of one run against one device (`device` describes it: kind, port, identity)."""

    device: dict[str, object]
    checks: list[CheckResult] = field(default_factory=list)
    duration_s: float = 0.0

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.passed]

    def to_dict(self) -> dict[str, object]:
        return {
            "device": self.device,
            "passed": self.passed,
            "duration_s": round(self.duration_s, 3),
            "checks": [c.to_dict() for c in self.checks],
        }

    def table(self) -> str:
        """Check, result, measured, expected; then the detail of every failed check."""
        rows = [("check", "result", "measured", "expected")]
        rows += [
            (c.name, "PASS" if c.passed else "FAIL", _cell(c.measured), _cell(c.expected))
            for c in self.checks
        ]
        widths = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = [
            "  ".join(cell.ljust(w) for cell, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
            for r in rows
        ]
        lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * len(rows[0][3]))
        failed = [c for c in self.checks if not c.passed]
        summary = f"{len(self.checks) - len(failed)}/{len(self.checks)} checks passed"
        lines += ["", f"{summary} in {self.duration_s:.1f} s ({_describe(self.device)})"]
        by_reason: dict[str, list[str]] = {}
        for c in failed:  # a silent device fails everything for one reason: say it once
            by_reason.setdefault(c.detail or c.measured, []).append(c.name)
        for reason, names in by_reason.items():
            who = names[0] if len(names) == 1 else f"{names[0]} and {len(names) - 1} more"
            lines.append(f"  {who}: {reason}")
        return "\n".join(lines)

    def junit_xml(self) -> bytes:
        """JUnit XML (the `testsuites` form Jenkins, GitLab and GitHub reporters read)."""
        kind = str(self.device.get("kind", "device"))
        failures = len(self.failed())
        counts = {"tests": str(len(self.checks)), "failures": str(failures), "errors": "0"}
        root = ET.Element("testsuites", {**counts, "time": f"{self.duration_s:.3f}"})
        suite = ET.SubElement(
            root,
            "testsuite",
            {
                "name": f"dcl-hil conformance {kind}",
                **counts,
                "skipped": "0",
                "time": f"{self.duration_s:.3f}",
            },
        )
        props = ET.SubElement(suite, "properties")
        for key, value in self.device.items():
            ET.SubElement(props, "property", {"name": str(key), "value": str(value)})
        for c in self.checks:
            case = ET.SubElement(suite, "testcase", {"classname": kind, "name": c.name})
            if not c.passed:
                failure = ET.SubElement(
                    case, "failure", {"message": c.detail or c.measured, "type": "NonConformance"}
                )
                failure.text = f"measured: {c.measured}\nexpected: {c.expected}\n{c.detail}"
            out = ET.SubElement(case, "system-out")
            out.text = f"measured: {c.measured}\nexpected: {c.expected}"
        ET.indent(root)
        return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _cell(text: str) -> str:
    return text if len(text) <= _CELL else text[: _CELL - 1] + "…"


def _describe(device: dict[str, object]) -> str:
    return ", ".join(f"{k} {v}" for k, v in device.items())
