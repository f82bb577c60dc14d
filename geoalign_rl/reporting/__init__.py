"""Evaluation records and reports: the append-only episode log, Wilson intervals, tables and figures."""
