"""Forensic analysis of crashes (paper Sec. V-D): find collisions, judge them with γ and the
RA-CBF constraint, and compare with the rule-based verdict of Responsibility-Sensitive Safety."""

from racbf.forensics.crashes import Crash, find_crashes
from racbf.forensics.rss import NOT_APPLICABLE, RssConfig, RssVerdict, rss_verdict
from racbf.forensics.verdict import (
    UNCLEAR,
    CrashAnalysis,
    GammaFn,
    VerdictConfig,
    analyze_crash,
    even_split,
)

__all__ = [
    "NOT_APPLICABLE",
    "UNCLEAR",
    "Crash",
    "CrashAnalysis",
    "GammaFn",
    "RssConfig",
    "RssVerdict",
    "VerdictConfig",
    "analyze_crash",
    "even_split",
    "find_crashes",
    "rss_verdict",
]
