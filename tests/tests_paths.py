"""Paths the tests share."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAPER_PID = REPO / "deployments" / "paper_pid.toml"
