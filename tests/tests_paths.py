"""Paths the tests share."""

from pathlib import Path

from rehabpm.paths import PAPER_DEPLOYMENT

REPO = Path(__file__).resolve().parents[1]
PAPER_PID = PAPER_DEPLOYMENT
