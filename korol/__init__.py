"""korol: KOROL (CoRL 2024) as a library: Koopman core, tasks, data, models, training, evaluation."""

__version__ = "0.1.0"
