"""Evaluation: carrying out planned robot-state sequences in simulation, success statistics."""

from korol.evaluation.execute import execute_plan

__all__ = ["execute_plan"]
