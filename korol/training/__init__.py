"""Training: the inverse-dynamics controller, and the methods (KODex, KOROL) behind a registry."""
