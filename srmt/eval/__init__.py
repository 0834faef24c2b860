"""Evaluation: running policies on test suites, statistics, reports and figures."""
