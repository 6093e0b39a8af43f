"""Acting in a task's simulator: the agent contract (``agent``), carrying out plans and letting
agents act (``execute``), the inverse-dynamics controller at run time (``controller``).
Evaluation, the controller's training check and the episode viewer stand on it."""
