"""Training: the inverse-dynamics controller (``controller``); each method trains its own model
(``korol.methods``, KOROL's Algorithm 1 in ``korol.methods.korol.train``)."""
