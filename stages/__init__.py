"""Thin command-line stages over the korol library, one per DVC stage (``korol-stage --help``)."""
