"""Scoring posteriors: recall, point-estimate errors, mode coverage and precision, trajectory metrics."""
