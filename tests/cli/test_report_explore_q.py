"""The report's exploration headline (the demo's NBV step): Q of eq. 6.5 with its terms."""

from __future__ import annotations

from pathlib import Path

from mapqual_cli.report.headline import Finding, _explore
from mapqual_cli.report.model import Section


def _sentence(summary: dict) -> str:
    s = Section("explore", Path("explore"), Path("."))
    s.data["explore"] = summary
    f = Finding("explore", "explore")
    _explore(s, f)
    return f.sentences[0]


def test_explore_headline_reports_q_and_its_terms():
    summary = {
        "goals": 7,
        "final_discovered": 0.717,
        "final_Q": 0.1076,
        "quality": {"Q": 0.1076, "Q_occ": 0.0370, "Q_empty": 0.1168},
        "provenance": {"parameters": {"explore": {"policy": "nobs", "q_norm": "thesis"}}},
    }
    text = _sentence(summary)
    assert "Q = 0.108" in text and "Q_occ 0.037" in text and "Q_empty 0.117" in text
    assert "eq. 6.5, thesis bounds" in text and "nobs policy" in text


def test_explore_headline_without_terms_keeps_q_only():
    text = _sentence({"goals": 1, "final_Q": 0.5})
    assert "Q = 0.5" in text and "Q_occ" not in text
