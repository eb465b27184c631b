"""Evaluation: metrics, baselines and reports (paper Sec. 6)."""
