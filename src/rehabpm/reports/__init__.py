"""Reports: figures and summaries built on the kinematics (matplotlib lives only here)."""
