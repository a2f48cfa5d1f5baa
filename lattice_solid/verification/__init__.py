"""Verification: the case registry (``registry``), the cases (``cases``) and the report (``report``)."""
from .registry import CASES, Case, Outcome, case, check, load_all

__all__ = ["CASES", "Case", "Outcome", "case", "check", "load_all"]
