"""Models: the inverse-dynamics controller MLP and KOROL's image encoder."""
