"""Evaluation: replaying events through methods, Table I metrics, consistency, link bytes."""
