"""Evaluation: cases run in simulation against the expert's runs (``evaluate``, ``expert_runs``),
success statistics, and the linear probe of learned features (``probe``)."""
